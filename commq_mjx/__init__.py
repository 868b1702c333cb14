"""commq_mjx: GPU-batched community-aware multi-robot Q-learning on MJX.

Importing the package (or `commq_mjx.config`) loads neither brax nor MuJoCo; the environment
is registered with Brax as `commq_nav` when `commq_mjx.env` is imported (or `commq_mjx.CommqNavEnv`
is first used).
"""

from commq_mjx.config import (
    CommunityConfig,
    ControlConfig,
    DiscretizerConfig,
    LearnerConfig,
    LoopConfig,
    RunConfig,
    ScenarioConfig,
)
from commq_mjx.geometry import Obstacle

__version__ = "0.2.0"
ENV_NAME = "commq_nav"


def __getattr__(name):
    if name == "CommqNavEnv":
        from commq_mjx.env import CommqNavEnv

        return CommqNavEnv
    raise AttributeError(f"module 'commq_mjx' has no attribute {name!r}")


__all__ = ["CommqNavEnv", "CommunityConfig", "ControlConfig", "DiscretizerConfig", "LearnerConfig", "LoopConfig",
           "Obstacle", "RunConfig", "ScenarioConfig", "ENV_NAME", "__version__"]
