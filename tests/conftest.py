"""Shared, session-scoped environments and jitted functions: each distinct shape compiles once."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import pytest

from commq_mjx.config import CommunityConfig, ScenarioConfig
from commq_mjx.env import CommqNavEnv

SMALL = dict(num_robots=6, num_communities=2, episode_steps=60)


class Jitted:
    """An env with its jitted reset/step (single world and vmapped)."""

    def __init__(self, env):
        self.env = env
        self.reset = jax.jit(env.reset)
        self.step = jax.jit(env.step)
        self.vreset = jax.jit(jax.vmap(env.reset))
        self.vstep = jax.jit(jax.vmap(env.step))
        self.reset_to = jax.jit(env.reset_to)


@pytest.fixture(scope="session")
def small():
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL)))


@pytest.fixture(scope="session")
def small_joint():
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL, mjx_layout="joint")))


@pytest.fixture(scope="session")
def small_detected():
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL), CommunityConfig(label_source="detected", detect_every=2)))
