"""Shared, session-scoped environments and jitted functions: each distinct shape compiles once."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import tempfile

import jax
import pytest

# Many tests build the same jitted functions (each training run compiles its chunk afresh); a
# persistent compilation cache turns the repeats into cache hits. Subprocesses inherit it.
_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "commq_mjx_jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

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
