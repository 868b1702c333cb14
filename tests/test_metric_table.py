"""The metric table (`metrics.METRICS`): it names every key a step emits, and one declaration is
all a metric needs to reach evaluation, the comparison and its reports."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import evaluation, training
from commq_mjx import metrics as M
from commq_mjx.config import ControlConfig, RunConfig, ScenarioConfig, validate
from commq_mjx.env import CommqNavEnv
from commq_mjx.experiment import report, statistics
from tests.conftest import SMALL


def _emitted(env) -> set[str]:
    """The keys of state.metrics after one real step (traced, not compiled)."""
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    n = jax.eval_shape(env.step, s, jnp.full((env.num_robots,), 12, jnp.int32))
    return set(n.metrics)


@pytest.fixture(scope="module")
def emitted() -> dict[bool, set[str]]:
    """safety filter on/off -> the keys a step emits."""
    return {on: _emitted(CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(safety_filter=on)))
            for on in (False, True)}


def test_every_key_a_step_emits_is_declared_and_every_declared_key_is_emitted(emitted):
    reads = {k for m in M.METRICS for k in m.reads}
    declared = reads | set(M.STEP_ONLY)
    for on, keys in emitted.items():
        assert keys - declared == set(), f"emitted with the filter {'on' if on else 'off'} but in no declaration"
    assert declared - emitted[True] == set(), "declared but never emitted"
    assert reads & set(M.STEP_ONLY) == set(), "both reduced and declared step-only"
    required = {k for m in M.METRICS if not m.optional for k in m.reads}
    assert required <= emitted[False]
    assert all(not set(m.reads) <= emitted[False] for m in M.METRICS if m.optional)  # optional for a reason
    assert set(M.step_reads(emitted[False])) == required and set(M.step_reads(emitted[True])) == reads


def test_the_table_holds_together():
    names = [m.name for m in M.METRICS]
    assert len(names) == len(set(names))
    curve = set(M.names("curve"))
    assert all(m.reduce.of in curve for m in M.METRICS if m.of_curve)  # a curve statistic reads a logged curve
    assert statistics.METRICS == M.names("comparison")
    with pytest.raises(ValueError, match="metric 'speed': a compared metric needs higher_is_better"):
        M.Metric("speed", M.per_step, reads=("env/speed",), shown=("comparison",))
    with pytest.raises(ValueError, match=r"metric 'speed': shown=\('figure',\) is invalid"):
        M.Metric("speed", M.per_step, reads=("env/speed",), shown=("figure",))


GOAL_DISTANCE = M.Metric("goal_distance", M.per_step, reads=("env/mean_goal_distance",), higher_is_better=False,
                         label="distance to goal (m)", shown=("comparison", "sweep", "printed"))


def test_one_declaration_reaches_evaluation_the_comparison_and_its_reports(monkeypatch, tmp_path):
    monkeypatch.setattr(M, "METRICS", M.METRICS + (GOAL_DISTANCE,))  # the one declaration
    run = validate(RunConfig().replace(**{"learner.name": "scripted", "scenario.num_robots": 6,
                                          "scenario.num_communities": 2, "scenario.episode_steps": 30}))
    env, agent = training.build(run)
    states = jax.tree.map(lambda x: x[None], agent.init(jax.random.PRNGKey(0)))
    _, traj, final = evaluation.make_rollout(env, agent, 2, trajectories=False)(states, jax.random.PRNGKey(1))
    summary = evaluation.summarize_seeds(env, traj, final)[0]
    d, running = traj["metrics"]["env/mean_goal_distance"][0], traj["running"][0]  # kept by the rollout
    assert summary["goal_distance"] == pytest.approx(float((d * running).sum() / running.sum()))
    assert 0.0 < summary["goal_distance"] < np.hypot(env.scenario.arena, env.scenario.arena)

    per_seed = lambda shift: [{**summary, "goal_distance": summary["goal_distance"] + shift + 0.1 * i}
                              for i in range(3)]
    stats = statistics.statistics({"near": per_seed(0.0), "far": per_seed(5.0)}, [("near", "far")])
    assert stats["table"]["goal_distance"]["far"]["mean"] == pytest.approx(summary["goal_distance"] + 5.1)
    assert stats["tests"]["near vs far: goal_distance"]["better"] == "near"  # lower is better
    assert "| goal_distance |" in report.markdown(stats, ["near", "far"])
    text = report.write_summary(str(tmp_path), [("near", "far")], {"n6-k2-lam0.5": stats})
    header = next(line for line in text.splitlines() if line.startswith("| setting |"))
    assert header.endswith(" | goal_distance (↓) |")  # a column of the summary, lower is better
    assert "goal_distance" in M.names("printed")
