"""The table's upper bound (commq_mjx.distill): a policy that already is a table distils back to
itself; aliasing and the separating features by hand."""

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import distill, evaluation, training
from tests.conftest import tiny_run


def test_a_table_policy_distils_back_to_itself_and_its_table_plays_the_same(monkeypatch):
    """Distilling a policy that acts on the table state alone loses nothing: every visited state's
    decisions are unanimous, the table is that policy's greedy table there, and as a fixed policy
    it plays the same episodes (the same success and formation error). The visited states are
    those of the counts distill itself made (kept as it made them, not traced and run again)."""
    made = []

    def kept(*a, _make=distill.make_counts):
        counts = _make(*a)
        return lambda *b: made.append(counts(*b)) or made[-1]

    monkeypatch.setattr(distill, "make_counts", kept)
    run = tiny_run("community", **{"loop.num_seeds": 2})
    env, agent = training.build(run)
    keys = jnp.stack([jax.random.PRNGKey(k) for k in range(2)])
    states = jax.vmap(agent.init)(keys)
    q = jax.random.normal(jax.random.PRNGKey(7), states.q.shape)
    states = states.replace(q=q)
    d = distill.distill(env, agent, states, 3, jax.random.PRNGKey(1), community=True)
    (out,) = made
    visited = out["counts"].sum(-1) > 0
    greedy = np.asarray(jnp.argmax(q[:, 0], -1))
    assert visited.sum() > 10 and (d.table[visited] == greedy[visited]).all()
    assert d.aliasing["split_states"] == 0 and d.aliasing["agreement"] == 1.0
    tables = distill.table_states(agent, d.table, env.num_actions)
    key = jax.random.PRNGKey(5)
    rollout = evaluation.make_rollout(env, agent, 3, trajectories=False)
    a = evaluation.summarize_seeds(env, *rollout(states, key)[1:])
    b = evaluation.summarize_seeds(env, *rollout(tables, key)[1:])
    for x, y in zip(a, b):  # the distillation's layouts differ from these: unvisited states may differ
        assert abs(x["success_rate"] - y["success_rate"]) <= 0.5
    c = evaluation.summarize_seeds(env, *rollout(tables, jax.random.PRNGKey(1))[1:])  # the layouts distilled from
    d0 = evaluation.summarize_seeds(env, *rollout(states, jax.random.PRNGKey(1))[1:])
    assert [r["success_rate"] for r in c] == [r["success_rate"] for r in d0]
    assert [r["formation_error"] for r in c] == [r["formation_error"] for r in d0]


def test_aliasing_and_the_table_by_hand():
    counts = np.zeros((1, 4, 3))
    counts[0, 0] = [5, 0, 0]  # unanimous
    counts[0, 1] = [3, 1, 0]  # split: 4 decisions, 3 agree
    counts[0, 2] = [0, 0, 2]  # unanimous; state 3 never visited
    a = distill.aliasing(counts)
    assert a["visited_states"] == 3 and a["split_states"] == 1 / 3
    assert a["split_decisions"] == 4 / 11 and a["agreement"] == 10 / 11
    assert distill.table_of(counts).tolist() == [[0, 0, 2, 0]]  # unvisited: the most frequent action overall


def test_the_feature_that_decides_the_split_state_is_found():
    """In the one split state, feature 0 is 0 when action 0 is taken and 1 when action 1 is;
    feature 1 is the same for both: all of feature 0's variance lies between the actions."""
    n = np.zeros((1, 2, 2))
    n[0, 0] = [2, 2]
    s1 = np.zeros((1, 2, 2, 2))
    s2 = np.zeros((1, 2, 2, 2))
    s1[0, 0, 1, 0] = 2.0  # action 1: feature 0 = 1 twice
    s2[0, 0, 1, 0] = 2.0
    s1[0, 0, :, 1] = 1.0  # feature 1 = 0.5 for every decision
    s2[0, 0, :, 1] = 0.5
    rows = distill.separating_features({"counts": n, "sum": s1, "sumsq": s2}, ["decides", "constant"], min_decisions=4)
    assert rows[0] == {"feature": "decides", "between_action_share": 1.0}
    assert rows[1]["between_action_share"] == 0.0
    few = distill.separating_features({"counts": n, "sum": s1, "sumsq": s2}, ["decides", "constant"], min_decisions=5)
    assert few[0]["between_action_share"] == 0.0  # a state of 4 decisions is left out at 5
