"""The learner protocol: a new learner is one module (here, one function) plus one registry
line, and learners import neither the environment nor the training loop."""

import ast
import os
import subprocess
import sys

import jax.numpy as jnp
import yaml

from commq_mjx import agents
from commq_mjx.agents.base import Agent, LearnerSpec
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
    agents.register(LearnerSpec(name="ahead", make=make_ahead, aliases={}))  # the one line
    try:
        run, last = train_tiny(tmp_path / "run", **{"learner.name": "ahead", "loop.steps": 100,
                                                    "loop.checkpoint_every": 100, "loop.eval_every": 50})
        assert run.learner.agent == "ahead-community"
        seen = [r["train/seen"] for r in rows(tmp_path / "run")]
        assert seen[0] > 0 and seen[1] > seen[0]  # the loop fed it transitions of active robots
        curve = (tmp_path / "run" / "curve.jsonl").read_text()
        assert curve.count("\n") == 3  # greedy evaluations at 0, 50, 100 through the same protocol
    finally:
        agents.unregister("ahead")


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
    code = ("import sys, commq_mjx.config, commq_mjx; "
            "print(any(m.split('.')[0] in ('brax', 'mujoco') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.stdout.strip() == "False", out.stderr[-2000:]


PLUGIN = '''
import dataclasses

import jax.numpy as jnp

from commq_mjx.agents.base import Agent, LearnerSpec
from commq_mjx.checks import Part, counts


@dataclasses.dataclass(frozen=True)
class SteadyConfig(Part):
    """Every robot takes one action."""

    action: int = 12
    """The action index."""

    def _check(self):
        counts(self, ("action",), low=0)


def make(cfg, spec):
    seen = lambda ts, tr: ts + jnp.sum(tr.mask)
    return Agent(name="steady", describe=f"always action {cfg.steady.action}", init=lambda key: jnp.zeros(()),
                 act=lambda ts, obs, key, greedy: jnp.full(obs.state.shape, cfg.steady.action, jnp.int32),
                 update=lambda ts, tr: (seen(ts, tr), {"train/seen": seen(ts, tr),
                                                       "train/rollout": jnp.float32(tr.r.shape[-2])}),
                 epsilon=lambda ts: jnp.zeros(()))


SPEC = LearnerSpec(name="steady", make=make, config=SteadyConfig, aliases={"steady": "community"},
                   rollout_steps=10, arms={"steady": {}})
'''


def test_a_learner_of_another_package_is_its_module_and_one_entry_point(tmp_path):
    """A learner with a config part of its own, in a package outside the project: its module and
    one entry point (`commq_mjx.learners`) give it a name, an alias, its flags, its rollout
    length and its arms."""
    site = tmp_path / "site"
    (site / "steady-0.1.dist-info").mkdir(parents=True)
    (site / "steady_learner.py").write_text(PLUGIN)
    (site / "steady-0.1.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: steady\nVersion: 0.1\n")
    (site / "steady-0.1.dist-info" / "entry_points.txt").write_text("[commq_mjx.learners]\nsteady = steady_learner\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), ROOT])}
    flags = ["--agent", "steady", "--learner.steady.action", "7", "--scenario", "formation", "--num-robots", "4",
             "--num-communities", "2", "--arena-size", "20", "--region-half-size", "2", "--episode-steps", "50",
             "--num-worlds", "4", "--steps", "20", "--chunk", "20", "--checkpoint-every", "20", "--eval-every", "0",
             "--no-tensorboard", "--out", str(tmp_path / "run")]
    out = subprocess.run([sys.executable, "-m", "train.train", *flags], capture_output=True, text=True, cwd=ROOT,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "always action 7" in out.stderr
    saved = yaml.safe_load((tmp_path / "run" / "run.yaml").read_text())
    assert saved["learner"]["steady"] == {"action": 7} and saved["loop"]["rollout_steps"] == 10
    rows_ = [r for r in rows(tmp_path / "run")]
    assert rows_[-1]["train/rollout"] == 10.0 and rows_[-1]["train/seen"] > 0
    arms = subprocess.run([sys.executable, "-c", "from commq_mjx.experiment import arms as e; print(sorted(e.ARMS))"],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=300).stdout
    assert "'steady-system'" in arms and "'steady-fair-baseline-system'" in arms


def test_every_learner_rule_is_declared_in_its_learners_module():
    """Issue 37: the DQN's td_lambda rule, the table's resolve and per-robot tables, the families'
    update passes and the DQN's update-fraction sweep sat in the config, evaluation, plan and
    benchmark modules, each naming its learner; they are `LearnerSpec` fields now."""
    import pytest

    from commq_mjx.config import RunConfig, resolve, validate
    from commq_mjx.experiment import plan
    from commq_mjx.run_evaluation import EvalError, eval_run

    with pytest.raises(ValueError, match=r"0 or None for learner.name='dqn' \(one-step targets; 'pqn' learns"):
        validate(RunConfig().replace(**{"learner.name": "dqn", "learner.td_lambda": 0.5}))
    table = RunConfig().replace(**{"learner.name": "tabular", "learner.tabular.tables": "per_robot",
                                   "learner.tabular.step_size": "decay", "loop.steps": 700})
    assert resolve(table).learner.tabular.alpha_decay_steps == 700
    with pytest.raises(EvalError, match="its learner keeps one Q-table per robot, so it evaluates on 30 robots only"):
        eval_run(table, {"scenario.num_robots": 20})
    assert plan.UPDATE_PASSES == {stem or s.name: p for s in agents.SPECS.values()
                                  for stem, p in s.update_passes.items()}
    assert agents.spec("dqn").update_fraction == "learner.dqn.update_fraction"
    outside = ["commq_mjx/config/schema.py", "commq_mjx/config/loading.py", "commq_mjx/run_evaluation.py",
               "commq_mjx/experiment/plan.py", "commq_mjx/benchmarks/train_step.py"]
    for path in outside:  # no comparison with a learner's name, no rule keyed by one
        tree = ast.parse(open(os.path.join(ROOT, path)).read())
        names = {c.value for node in ast.walk(tree) if isinstance(node, ast.Compare)
                 for c in [node.left, *node.comparators] if isinstance(c, ast.Constant)}
        keys = {k.value for node in ast.walk(tree) if isinstance(node, ast.Dict) for k in node.keys
                if isinstance(k, ast.Constant)}
        assert not (names | keys) & set(agents.SPECS), (path, (names | keys) & set(agents.SPECS))
