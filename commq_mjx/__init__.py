"""commq_mjx: GPU-batched community-aware multi-robot Q-learning on MJX."""

from brax import envs as _brax_envs

from commq_mjx.config import CommunityConfig, Obstacle, ScenarioConfig
from commq_mjx.env import CommqNavEnv

__version__ = "0.1.0"
ENV_NAME = "commq_nav"

_brax_envs.register_environment(ENV_NAME, CommqNavEnv)

__all__ = ["CommqNavEnv", "CommunityConfig", "Obstacle", "ScenarioConfig", "ENV_NAME", "__version__"]
