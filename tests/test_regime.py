"""The regime the method works in: the time limit derived from the layout, the defaults against
Table 1 (a preset away), the epsilon schedule as a fraction of the run and the scripted controller.
The controller arm and the fair pair in a quick comparison: tests/test_eval.py."""

import math
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from commq_mjx import agents, layout
from commq_mjx.agents.base import EnvShape, Observation
from commq_mjx.agents.scripted import goal_seeking
from commq_mjx.config import ControlConfig, RunConfig, ScenarioConfig, load_file, resolve
from commq_mjx.env import CommqNavEnv
from commq_mjx.run_evaluation import EvalArgs, evaluate
from tests.conftest import ROOT, train_tiny
from train import train as tr


def test_time_limit_rule_by_hand_on_parallel_paths():
    """Two one-robot communities on parallel paths in a 20 m arena: region half 2 m around
    (2.8, 5) and (2.8, 15), goals at (17.2, 5) and (17.2, 15). The farthest start is a far
    corner: sqrt(16.4^2 + 2^2) m, and the limit ceil(c * that / (v dt))."""
    cfg = ScenarioConfig(name="formation", num_robots=2, num_communities=2, arena_size=20.0, region_half_size=2.0)
    far = math.hypot(17.2 - (2.8 - 2.0), 2.0)
    assert layout.longest_travel(cfg) == pytest.approx(far, rel=1e-6)
    assert layout.episode_limit(cfg) == math.ceil(3.5 * far / 0.1) == 579
    slow = ScenarioConfig(name="formation", num_robots=2, num_communities=2, arena_size=20.0, region_half_size=2.0,
                          max_speed=0.5, decision_dt=0.2, time_limit_factor=2.0)
    assert layout.episode_limit(slow) == math.ceil(2.0 * far / (0.5 * 0.2)) == 331
    fixed = ScenarioConfig(name="formation", num_robots=2, num_communities=2, arena_size=20.0, region_half_size=2.0,
                           episode_steps=77)
    assert layout.episode_limit(fixed) == 77


def test_time_limit_rule_by_hand_on_the_crossing():
    """Three one-robot communities on a circle of radius 0.36 L, each going to the opposite point:
    the longest travel is the largest distance from a region corner to the opposite point."""
    L, h = 50.0, 5.0
    cfg = ScenarioConfig(name="crossing", num_robots=3, num_communities=3, region_half_size=h)
    c = np.array([L / 2, L / 2])
    far = 0.0
    for k in range(3):
        a = 2 * np.pi * k / 3
        start = c + 0.36 * L * np.array([np.cos(a), np.sin(a)])
        goal = c + 0.36 * L * np.array([np.cos(a + np.pi), np.sin(a + np.pi)])
        for sx in (-1, 1):
            for sy in (-1, 1):
                far = max(far, float(np.linalg.norm(goal - (start + h * np.array([sx, sy])))))
    assert layout.longest_travel(cfg) == pytest.approx(far, rel=1e-6)
    assert layout.episode_limit(cfg) == math.ceil(3.5 * far / 0.1)


def test_the_env_truncates_at_the_derived_limit():
    cfg = ScenarioConfig(name="formation", num_robots=2, num_communities=2, arena_size=20.0, region_half_size=2.0,
                         time_limit_factor=0.1)  # ceil(0.1 * 16.52 / 0.1) = 17 decisions
    env = CommqNavEnv(cfg, control=ControlConfig.off())
    assert env.episode_steps == 17
    step = jax.jit(env.step)
    s = env.reset(jax.random.PRNGKey(0))
    stop = jnp.full((2,), 2, jnp.int32)
    for t in range(1, 18):
        s = step(s, stop)
        assert bool(s.done) == (t == 17), t
    assert bool(s.info["world"].time_up)


def test_table1_preset_holds_the_papers_values_and_the_defaults_depart_where_documented():
    t = load_file("table1")
    assert t.learner.gamma == 0.95 and t.learner.tabular.alpha == 0.1
    assert t.scenario.arena == 50.0 and t.scenario.max_speed == 1.0 and t.scenario.max_turn_rate == 1.0
    assert t.scenario.decision_dt == 0.1 and 20 <= t.scenario.num_robots <= 40 and 3 <= t.scenario.num_communities <= 5
    assert 0.3 <= t.community.lam <= 0.6 and 5000 <= t.loop.steps <= 10000
    assert t.scenario.episode_steps is None  # Table 1 gives no episode length
    assert load_file("table1-60s").scenario.episode_steps == 600
    for name in ("table1", "table1-60s"):  # the paper's learner, so its alpha is used
        assert (load_file(name).learner.name, load_file(name).learner.state) == ("tabular", "community"), name
    d = RunConfig()
    assert d.learner.gamma == 0.99 and d.learner.tabular.alpha == 0.1
    assert d.control.safety_filter and d.control.exchange and d.control.formation_blend == 0.1
    readme = open(os.path.join(ROOT, "docs", "GUIDE.md")).read()
    assert "--config table1" in readme and "Defaults and Table 1" in readme


def test_a_preset_is_one_flag_away_and_a_wrong_name_is_one_line(capsys):
    assert tr.main(["--config", "table1", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "gamma: 0.95" in out and "alpha: 0.1" in out
    assert tr.main(["--config", "table7", "--print-config"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config='table7' is invalid" in err[0] and "table1" in err[0]


def test_table1_trains_the_papers_learner_and_flags_on_top_of_it_win():
    """`--config table1` kept the default deep learner, so its tabular alpha did nothing."""
    run = tr._parse(["--config", "table1"]).run
    assert (run.learner.name, run.learner.state, run.learner.gamma) == ("tabular", "community", 0.95)
    for flags in (["--agent", "pqn"], ["--learner.name", "pqn"]):  # the deep variant, beside it
        run = tr._parse(["--config", "table1", *flags]).run
        assert (run.learner.name, run.learner.state, run.learner.gamma) == ("pqn", "community", 0.95), flags
    assert tr._parse(["--config", "table1", "--gamma", "0.9", "--agent", "baseline"]).run.learner.gamma == 0.9


def test_epsilon_decays_over_a_fraction_of_the_run_and_a_resumed_run_keeps_it(tmp_path):
    run = RunConfig().replace(**{"loop.steps": 1000, "learner.eps_decay_frac": 0.25})
    assert run.learner.eps_decay_steps is None and resolve(run).learner.eps_decay_steps == 250
    assert resolve(resolve(run).replace(**{"loop.steps": 4000})).learner.eps_decay_steps == 250
    out = tmp_path / "r"
    train_tiny(out, **{"learner.eps_decay_steps": None, "loop.steps": 100})
    assert yaml.safe_load((out / "run.yaml").read_text())["learner"]["eps_decay_steps"] == 40
    assert tr.main(["--out", str(out), "--resume", "--steps", "200", "--no-progress", "--no-tensorboard"]) == 0
    stored = yaml.safe_load((out / "run.yaml").read_text())
    assert stored["learner"]["eps_decay_steps"] == 40 and stored["loop"]["steps"] == 200


def test_scripted_policy_turns_toward_the_goal_and_slows_near_it():
    spec = EnvShape(num_robots=3, num_actions=15, num_states=1, observation_size=13, arena_size=50.0,
                   max_speed=1.0, max_turn_rate=1.0)
    f = np.zeros((3, 13), np.float32)
    f[0, :3] = (20 / 50, 1.0, 0.0)  # 20 m straight ahead
    f[1, :3] = (20 / 50, 0.0, 1.0)  # 20 m to the left
    f[2, :3] = (0.6 / 50, -np.sqrt(0.5), -np.sqrt(0.5))  # 0.6 m behind on the right
    cmd = np.asarray(goal_seeking(jnp.asarray(f), spec))
    assert cmd[0] == pytest.approx([1.0, 0.0], abs=1e-6)
    assert cmd[1] == pytest.approx([1.0, 1.0], abs=1e-6)  # clipped turn, slow only when close
    assert cmd[2] == pytest.approx([0.3, -1.0], abs=1e-6)
    agent = agents.make_agent(RunConfig().learner.__class__(name="scripted", eps_decay_steps=1), spec)
    assert not agent.learns and not agents.learns("scripted") and agents.learns("tabular")
    st = agent.init(jax.random.PRNGKey(0))
    a = agent.act(st, Observation(features=jnp.asarray(f), state=jnp.zeros(3, jnp.int32)), None, True)
    assert a.shape == (3, 2) and a.dtype == jnp.float32


def test_a_run_directory_of_the_previous_version_still_evaluates(tmp_path):
    """tests/data/run-v0.2 is the default run as the previous version wrote it (60 s episodes,
    gamma 0.95, a fixed epsilon decay, none of the newer fields): it evaluates as it was trained."""
    old = tmp_path / "old"
    shutil.copytree(os.path.join(ROOT, "tests", "data", "run-v0.2"), old)
    res = evaluate(EvalArgs(str(old), episodes=2, figures=False, out=str(tmp_path / "ev")))
    assert res["per_seed"][0]["episode_limit"] == 600 and res["checkpoint_step"] == 8000
    assert 0.0 <= res["robot_arrival_rate"] <= 1.0 and res["num_robots"] == 30
