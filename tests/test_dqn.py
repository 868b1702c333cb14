"""The deep Q-learner: a known MDP through the same update path, learning on robots, checkpoints."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import driver, training
from commq_mjx.agents import dqn
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
from commq_mjx.runs import RunError
from tests.conftest import learner_config, restore_final, returns, rows, train_tiny
from tests.test_tabular import chain_mdp, value_iteration
from tests.test_training import LEARNING_MARGIN


def test_greedy_policy_matches_value_iteration_on_chain_features():
    """A 7-state chain rendered as one-hot features; the reward favours left from the middle
    of the chain's left half and right elsewhere, so the optimal policy is not all one action."""
    n = 7
    nxt, rew, term = chain_mdp(n)
    # second goal at state 0 worth more nearby: left is optimal from states 1-2, right from 3-5
    nxt_left_goal = nxt.copy()
    rew = rew.copy()
    rew[1, 0] = 1.2
    term = term.copy()
    term[1, 0] = True
    cfg = learner_config("dqn", hidden=(32,), lr=3e-3, gamma=0.9, target_every=20, lr_decay_steps=3000)
    q_star = value_iteration(nxt_left_goal, rew, term, cfg.gamma)
    want = q_star.argmax(1)[1: n - 1]
    feats = jnp.eye(n)
    b = 256
    nxt_j, rew_j, term_j = map(jnp.asarray, (nxt_left_goal, rew, term))

    @jax.jit
    def train(ts, key):
        def body(ts, k):
            k1, k2 = jax.random.split(k)
            s = jax.random.randint(k1, (b, 1), 1, n - 1)
            a = jax.random.randint(k2, (b, 1), 0, 2)
            s2 = nxt_j[s, a]
            ts, m = dqn.update(cfg, ts, feats[s], a, rew_j[s, a], feats[s2], term_j[s, a],
                               jnp.ones_like(s, bool), 2)
            return ts, m["train/loss"]
        return jax.lax.scan(body, ts, jax.random.split(key, 2500))

    ts, loss = train(dqn.init(cfg, n, 2, jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    greedy = np.asarray(dqn.act(cfg, ts, feats[1: n - 1][None], jax.random.PRNGKey(2), 2, greedy=True))[0]
    np.testing.assert_array_equal(greedy, want)
    assert float(loss[-100:].mean()) < 0.1 * float(loss[:100].mean())


def test_short_dqn_training_beats_a_broken_learner(tmp_path, monkeypatch):
    kw = {"loop.num_worlds": 64, "loop.steps": 1600, "loop.chunk": 100, "loop.checkpoint_every": 1600,
          "learner.dqn.lr_decay_steps": 1600}
    train_tiny(tmp_path / "dqn", "dqn-baseline", **kw)
    first, last = returns(tmp_path / "dqn")
    monkeypatch.setattr(dqn, "update", lambda cfg, ts, *a: (ts.replace(step=ts.step + 1), {}))
    train_tiny(tmp_path / "broken", "dqn-baseline", **kw)
    _, broken = returns(tmp_path / "broken")
    print(f"\ndqn-baseline episode return first {first:.1f} last {last:.1f}; broken last {broken:.1f}")
    assert last - first > 10.0
    assert last > broken + LEARNING_MARGIN["baseline"]


def test_dqn_resume_equals_uninterrupted_and_shape_mismatch_is_clear(tmp_path):
    full, _ = train_tiny(tmp_path / "full", "dqn")
    part, _ = train_tiny(tmp_path / "part", "dqn", **{"loop.steps": 100})
    driver.train(part.replace(**{"loop.steps": 200}), str(tmp_path / "part"), resume=True, progress=False)
    a, _ = restore_final(full, tmp_path / "full")
    b, meta = restore_final(full, tmp_path / "part")
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert rows(tmp_path / "full") == rows(tmp_path / "part")
    assert meta["run"]["learner"]["dqn"]["hidden"] == [128, 128] and "tabular" not in meta["run"]["learner"]
    assert type(b["agent"].opt_state) is type(a["agent"].opt_state)  # optax state keeps its types
    # a network of another shape does not restore into this checkpoint
    other = full.replace(**{"learner.dqn.hidden": (64,)})
    env, agent = training.build(other)
    target = training.to_host(training.pack(env, training.init_carry(env, agent, other.loop.num_worlds,
                                                                     training.seed_keys(0, 1))))
    with pytest.raises(CheckpointError):
        RunCheckpoints(str(tmp_path / "full"), create=False).restore(target)
    with pytest.raises(RunError, match="hidden"):
        driver.train(other.replace(**{"loop.steps": 300}), str(tmp_path / "full"), resume=True, progress=False)


@pytest.mark.parametrize("field,value", [("hidden", ()), ("lr", 0.0), ("gamma", 1.0), ("target_every", 0),
                                         ("update_fraction", 0.0), ("update_fraction", 1.5)])
def test_invalid_dqn_values_raise(field, value):
    with pytest.raises(ValueError, match=field):
        learner_config("dqn", **{field: value})


def test_a_gradient_step_reads_only_its_rotating_slice_of_worlds():
    """update_fraction 0.25 of 8 worlds: steps read worlds 0-1, 2-3, 4-5, 6-7, then 0-1 again;
    a step's result does not depend on the worlds outside its slice (NaN there changes nothing)."""
    np.testing.assert_array_equal(dqn.world_slice(jnp.int32(0), 8, 0.25), [0, 1])
    np.testing.assert_array_equal(dqn.world_slice(jnp.int32(3), 8, 0.25), [6, 7])
    np.testing.assert_array_equal(dqn.world_slice(jnp.int32(4), 8, 0.25), [0, 1])
    np.testing.assert_array_equal(dqn.world_slice(jnp.int32(1), 5, 0.5), [3, 4, 0])  # ceil(2.5), wrapping
    cfg = learner_config("dqn", hidden=(8,), update_fraction=0.25)
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    obs, nxt = jax.random.normal(k[0], (8, 3, 4)), jax.random.normal(k[1], (8, 3, 4))
    a = jax.random.randint(k[2], (8, 3), 0, 2)
    r, term, mask = jnp.ones((8, 3)), jnp.zeros((8, 3), bool), jnp.ones((8, 3), bool)
    ts = dqn.init(cfg, 4, 2, jax.random.PRNGKey(1))
    poisoned = r.at[2:].set(jnp.nan)  # step 0 reads worlds 0-1 only
    one, _ = dqn.update(cfg, ts, obs, a, r, nxt, term, mask, 2)
    two, _ = dqn.update(cfg, ts, obs, a, poisoned, nxt, term, mask, 2)
    for x, y in zip(jax.tree.leaves(one.params), jax.tree.leaves(two.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    full = dataclasses.replace(cfg, dqn=dataclasses.replace(cfg.dqn, update_fraction=1.0))
    three, _ = dqn.update(full, ts, obs, a, poisoned, nxt, term, mask, 2)
    assert not np.isfinite(np.asarray(jax.tree.leaves(three.params)[0])).all()
