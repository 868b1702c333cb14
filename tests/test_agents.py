"""The learner protocol: a new learner is one module (here, one function) plus one registry
line, and learners import neither the environment nor the training loop."""

import ast
import os

import jax.numpy as jnp

from commq_mjx import agents
from commq_mjx.agents.base import Agent
from tests.conftest import ROOT, rows, train_tiny


def make_ahead(cfg, spec):
    """A learner that always drives full speed ahead and counts the transitions it is given."""
    return Agent(
        name="ahead", describe=f"always full speed ahead ({spec.num_actions} actions)",
        init=lambda key: jnp.zeros((), jnp.float32),
        act=lambda ts, obs, key, greedy: jnp.full(obs.state.shape, 12, jnp.int32),
        update=lambda ts, tr: (ts + jnp.sum(tr.mask), {"train/seen": ts + jnp.sum(tr.mask)}),
        epsilon=lambda ts: jnp.zeros(()),
    )


def test_a_new_learner_is_one_file_and_one_registry_line(tmp_path):
    agents.register("ahead", make_ahead)  # the one line
    try:
        run, last = train_tiny(tmp_path / "run", **{"learner.name": "ahead", "loop.steps": 100,
                                                    "loop.checkpoint_every": 100, "loop.eval_every": 50})
        assert run.learner.agent == "ahead-community"
        seen = [r["train/seen"] for r in rows(tmp_path / "run")]
        assert seen[0] > 0 and seen[1] > seen[0]  # the loop fed it transitions of active robots
        curve = (tmp_path / "run" / "curve.jsonl").read_text()
        assert curve.count("\n") == 3  # greedy evaluations at 0, 50, 100 through the same protocol
    finally:
        agents.LEARNERS.pop("ahead")


def test_learners_import_neither_env_nor_loop():
    folder = os.path.join(ROOT, "commq_mjx", "agents")
    banned = ("commq_mjx.env", "commq_mjx.training", "brax", "mujoco", "commq_mjx.evaluation")
    for name in os.listdir(folder):
        if not name.endswith(".py"):
            continue
        tree = ast.parse(open(os.path.join(folder, name)).read())
        imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        imported += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        bad = [m for m in imported if m.startswith(banned)]
        assert not bad, (name, bad)


def test_config_imports_neither_brax_nor_mujoco():
    import subprocess
    import sys

    code = ("import sys, commq_mjx.config, commq_mjx; "
            "print(any(m.split('.')[0] in ('brax', 'mujoco') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.stdout.strip() == "False", out.stderr[-2000:]
