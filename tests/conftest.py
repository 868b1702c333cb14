"""Shared, session-scoped environments and jitted functions: each distinct shape compiles once."""

import dataclasses
import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # before jax is imported

import jax
import numpy as np
import pytest

# Many tests build the same jitted functions (each training run compiles its chunk afresh); a
# persistent compilation cache turns the repeats into cache hits. Subprocesses inherit it.
_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "commq_mjx_jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from commq_mjx import training
from commq_mjx.agents import aliases
from commq_mjx.checkpoint import RunCheckpoints
from commq_mjx.config import (
    LEARNERS,
    CommunityConfig,
    ControlConfig,
    LearnerConfig,
    RunConfig,
    ScenarioConfig,
    validate,
)
from commq_mjx.driver import train
from commq_mjx.env import CommqNavEnv
from commq_mjx.runs import read_metrics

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
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off()))


@pytest.fixture(scope="session")
def small_joint():
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL, mjx_layout="joint"), control=ControlConfig.off()))


@pytest.fixture(scope="session")
def small_detected():
    return Jitted(CommqNavEnv(ScenarioConfig(**SMALL), CommunityConfig(label_source="detected", detect_every=2),
                              ControlConfig.off()))


def learner_config(name: str = "tabular", **kw):
    """A LearnerConfig from flat keywords: shared fields (gamma, eps_*) and the learner's own."""
    own_cls = LEARNERS[name].config
    own_names = {f.name for f in dataclasses.fields(own_cls)}
    own = own_cls(**{k: v for k, v in kw.items() if k in own_names})
    shared = {"eps_decay_steps": 3000, **{k: v for k, v in kw.items() if k not in own_names}}
    return LearnerConfig(name=name, **{name: own}, **shared)


# ----------------------------------------------------------------------------- training runs
# The smallest scenario: 4 robots in 2 communities on parallel 14 m paths in a 20 m arena, the
# control layer off (tests of the control layer switch it on themselves).
TINY = {"scenario.name": "formation", "scenario.num_robots": 4, "scenario.num_communities": 2,
        "scenario.arena_size": 20.0, "scenario.region_half_size": 2.0, "scenario.episode_steps": 200,
        "learner.eps_decay_steps": 750, "control.formation_blend": 0.0, "control.safety_filter": False,
        "loop.num_worlds": 16, "loop.steps": 200, "loop.chunk": 50,
        "loop.checkpoint_every": 100, "loop.eval_every": 0}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Where the longest tests are (multi-process training, seeds in one program, the notebook, the
# learning tests): collected first, so that two xdist workers do not end on them one after another.
FIRST = ("test_training.py", "test_walkthrough.py", "test_rollouts.py", "test_dqn.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))  # stable: each module keeps its order


def with_xla_flags(*flags: str) -> dict:
    """The environment for a subprocess of tiny runs, with `flags` added to XLA's: LLVM without its
    optimisation passes, which compiles a tiny run's programs in about a third less time (they run
    ~2.5x slower, which tens of steps do not notice)."""
    return {**os.environ, "JAX_PLATFORMS": "cpu",
            "XLA_FLAGS": " ".join((os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0") + flags)}


def tiny_run(agent: str = "community", **overrides):
    """The tiny run config, with dotted overrides ({'loop.steps': 100})."""
    name, state = aliases()[agent]
    return validate(RunConfig().replace(**{**TINY, "learner.name": name, "learner.state": state, **overrides}))


def train_tiny(out, agent: str = "community", **overrides):
    """Trains the tiny run into `out` (no progress bar, no TensorBoard); returns (run, rows)."""
    run = tiny_run(agent, **overrides)
    return run, train(run, str(out), progress=False)


@pytest.fixture(scope="session")
def tiny100(tmp_path_factory):
    """The tiny run trained for 100 steps (tiny_run(**TINY100)), once per session: tests only read
    it, or copy it (shutil.copytree) into a run directory of their own before resuming it."""
    d = tmp_path_factory.mktemp("tiny100") / "run"
    train_tiny(d, **TINY100)
    return str(d)


TINY100 = {"loop.steps": 100}


@pytest.fixture(scope="session")
def four_world_run(tmp_path_factory):
    """The tiny run on 4 worlds for 50 steps (one checkpoint), once per session, for the tests
    of test_bad_input and test_commands that only read a run (or copy it first)."""
    d = tmp_path_factory.mktemp("four_worlds") / "run"
    train_tiny(d, **{"loop.steps": 50, "loop.checkpoint_every": 50, "loop.num_worlds": 4})
    return str(d)


def rows(run_dir, seed=None):
    r = read_metrics(os.path.join(str(run_dir), "metrics.jsonl"))
    return [x for x in r if seed is None or x["seed"] == seed]


def restore_final(run, run_dir):
    """(packed state, meta) of a run directory's latest checkpoint."""
    env, agent = training.build(run)
    # the packed state's shapes alone: tracing the reset is enough, nothing compiles or runs
    # (building the carry itself cost 2 s a call, most of a test that restores six runs)
    target = jax.eval_shape(lambda k: training.pack(env, training.init_carry(env, agent, run.loop.num_worlds, k)),
                            training.seed_keys(0, run.loop.num_seeds))
    with RunCheckpoints(str(run_dir), create=False) as ck:
        return ck.restore(target)


def snapshot(d):
    """{path: (size, mtime)} of every file under d: equal snapshots mean nothing was written."""
    out = {}
    for root, _, files in os.walk(str(d)):
        for f in files:
            p = os.path.join(root, f)
            out[p] = (os.path.getsize(p), os.path.getmtime(p))
    return out


def returns(run_dir, seed=None):
    """(first, last) mean episode return: the first chunk that finished episodes, the last 3."""
    r = [x["train/episode_return"] for x in rows(run_dir, seed) if x["train/episode_return"] is not None]
    return r[0], float(np.mean(r[-3:]))
