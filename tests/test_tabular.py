"""Formula 3: the batched update by hand (duplicates included) and convergence to Q* on a chain."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx.agents import tabular
from tests.conftest import learner_config


def test_update_by_hand_with_duplicates_in_batch():
    cfg = learner_config(alpha=0.1, gamma=0.9)
    ts = tabular.init(cfg, num_states=3, num_actions=2, num_robots=1)
    ts = ts.replace(q=ts.q.at[0, 1].set(jnp.asarray([2.0, 4.0])).at[0, 0, 1].set(1.0))
    # Four transitions (batch of 4 worlds, 1 robot): two hit (s=0, a=1), one (s=2, a=0) is
    # terminal, one is masked out.
    s = jnp.asarray([[0], [0], [2], [1]])
    a = jnp.asarray([[1], [1], [0], [0]])
    r = jnp.asarray([[1.0], [3.0], [5.0], [100.0]])
    s2 = jnp.asarray([[1], [2], [1], [1]])
    term = jnp.asarray([[False], [False], [True], [False]])
    mask = jnp.asarray([[True], [True], [True], [False]])
    new, m = tabular.update(cfg, ts, s, a, r, s2, term, mask)
    q = np.asarray(new.q[0])
    t1 = 1.0 + 0.9 * 4.0  # bootstraps from max Q(1, .) = 4
    t2 = 3.0 + 0.9 * 0.0  # max Q(2, .) = 0
    assert np.isclose(q[0, 1], 0.9 * 1.0 + 0.1 * (t1 + t2) / 2)  # one update to the mean target
    assert np.isclose(q[2, 0], 0.1 * 5.0)  # terminal: no bootstrap
    assert np.allclose(q[1], [2.0, 4.0])  # masked transition changed nothing
    assert q[0, 0] == 0.0 and int(new.step) == 1


def test_batch_order_does_not_matter():
    cfg = learner_config()
    key = jax.random.PRNGKey(0)
    ts = tabular.init(cfg, 5, 3, 1)
    ts = ts.replace(q=jax.random.normal(key, ts.q.shape))
    ks = jax.random.split(key, 4)
    s = jax.random.randint(ks[0], (64, 1), 0, 5)
    a = jax.random.randint(ks[1], (64, 1), 0, 3)
    r = jax.random.normal(ks[2], (64, 1))
    s2 = jax.random.randint(ks[3], (64, 1), 0, 5)
    t = jnp.zeros((64, 1), bool)
    m = jnp.ones((64, 1), bool)
    p = jax.random.permutation(key, 64)
    q1 = tabular.update(cfg, ts, s, a, r, s2, t, m)[0].q
    q2 = tabular.update(cfg, ts, s[p], a[p], r[p], s2[p], t[p], m[p])[0].q
    np.testing.assert_allclose(np.asarray(q1), np.asarray(q2), rtol=1e-6, atol=1e-6)


def test_per_robot_tables_are_separate():
    cfg = learner_config(tables="per_robot")
    ts = tabular.init(cfg, 2, 2, num_robots=3)
    assert ts.q.shape == (3, 2, 2)
    s = jnp.zeros((1, 3), jnp.int32)
    a = jnp.zeros((1, 3), jnp.int32)
    r = jnp.asarray([[1.0, 2.0, 3.0]])
    new, _ = tabular.update(cfg, ts, s, a, r, s, jnp.ones((1, 3), bool), jnp.ones((1, 3), bool))
    np.testing.assert_allclose(np.asarray(new.q[:, 0, 0]), [0.1, 0.2, 0.3])


def chain_mdp(n=6, step_cost=-0.1, goal_reward=1.0):
    """Deterministic chain: action 0 left, 1 right; reaching state n-1 ends the episode."""
    nxt = np.stack([np.maximum(np.arange(n) - 1, 0), np.minimum(np.arange(n) + 1, n - 1)], 1)
    rew = np.where(nxt == n - 1, goal_reward, step_cost)
    term = nxt == n - 1
    return nxt, rew, term


def value_iteration(nxt, rew, term, gamma, iters=2000):
    q = np.zeros(nxt.shape)
    for _ in range(iters):
        q = rew + gamma * np.where(term, 0.0, q.max(1)[nxt])
    return q


def test_converges_to_value_iteration_on_chain_mdp():
    cfg = learner_config(alpha=0.1, gamma=0.95)
    nxt, rew, term = chain_mdp()
    q_star = value_iteration(nxt, rew, term, cfg.gamma)
    n, b = nxt.shape[0], 128
    nxt_j, rew_j, term_j = map(jnp.asarray, (nxt, rew, term))

    @jax.jit
    def train(ts, key):
        def body(ts, k):
            k1, k2 = jax.random.split(k)
            s = jax.random.randint(k1, (b, 1), 0, n - 1)  # every non-terminal state, both actions
            a = jax.random.randint(k2, (b, 1), 0, 2)
            ts, _ = tabular.update(cfg, ts, s, a, rew_j[s, a], nxt_j[s, a], term_j[s, a], jnp.ones_like(s, bool))
            return ts, None
        ts, _ = jax.lax.scan(body, ts, jax.random.split(key, 1500))
        return ts

    ts = train(tabular.init(cfg, n, 2, 1), jax.random.PRNGKey(0))
    q = np.asarray(ts.q[0])
    np.testing.assert_allclose(q[: n - 1], q_star[: n - 1], atol=1e-3)
    greedy = np.asarray(tabular.act(cfg, ts, jnp.arange(n - 1)[None], jax.random.PRNGKey(1), greedy=True))[0]
    assert (greedy == 1).all()  # always head right, as value iteration says


def test_epsilon_schedule_is_linear_then_constant():
    cfg = learner_config(eps_start=1.0, eps_end=0.1, eps_decay_steps=100)
    e = lambda t: float(tabular.epsilon(cfg, jnp.asarray(t)))
    assert e(0) == 1.0 and np.isclose(e(50), 0.55) and np.isclose(e(100), 0.1) and np.isclose(e(10_000), 0.1)


@pytest.mark.parametrize("field,value", [("alpha", 0.0), ("alpha", 1.5), ("gamma", 1.0), ("tables", "one"),
                                         ("eps_end", 2.0), ("eps_decay_steps", 0)])
def test_invalid_learner_values_raise(field, value):
    with pytest.raises(ValueError, match=field):
        learner_config(**{field: value})


@pytest.mark.parametrize("rule", ["constant", "per_transition", "visits"])
def test_step_size_rules_by_hand(rule):
    """One entry hit by 4 transitions (targets 1..4, mean 2.5), then by 2 (targets 0): the value
    moves alpha (constant), 1 - (1 - alpha)^k (per transition) or k / (n + k) floored at
    alpha_min (visits: the running mean of every target) of the way to each step's mean."""
    cfg = learner_config(alpha=0.1, gamma=0.0, step_size=rule, alpha_min=0.05)
    ts = tabular.init(cfg, 3, 2, 4)
    s = jnp.zeros((4,), jnp.int32)
    r1 = jnp.array([1.0, 2.0, 3.0, 4.0])
    ts, _ = tabular.update(cfg, ts, s, s, r1, s, jnp.zeros(4, bool), jnp.ones(4, bool))
    first = {"constant": 0.25, "per_transition": (1 - 0.9 ** 4) * 2.5, "visits": 2.5}[rule]
    assert float(ts.q[0, 0, 0]) == pytest.approx(first, rel=1e-5)
    mask = jnp.array([True, True, False, False])
    ts, m = tabular.update(cfg, ts, s, s, jnp.zeros(4), s, jnp.zeros(4, bool), mask)
    a2 = {"constant": 0.1, "per_transition": 1 - 0.9 ** 2, "visits": 2 / 6}[rule]
    assert float(ts.q[0, 0, 0]) == pytest.approx((1 - a2) * first, rel=1e-5)
    assert float(m["train/entries_updated"]) == 1.0 and float(m["train/transitions_per_entry"]) == 2.0
    assert ts.q[0, 1:].sum() == 0.0  # no other entry moved


def test_the_experiments_tables_learn_on_the_motion_state_with_a_falling_step_size():
    """Issue 36: on the GPU both tables learn every Table 1 setting on the motion state with a
    falling step size (Formula 3 0.96 at 40/5, Q(lambda) 0.971 with spread 0.100) and on danger
    with a constant one neither does; every tabular arm of the experiment trains so, its step size
    falling over the arm's own budget, while a plain `--agent community` keeps the CPU's state."""
    from commq_mjx.config import RunConfig, resolve
    from commq_mjx.experiment import arms

    tables = [a for a, o in arms.ARMS.items() if o["learner.name"] == "tabular"]
    assert {"community-system", "fair-baseline-system", "baseline-system", "community", "baseline",
            "qlambda-system", "qlambda-fair-baseline-system"} <= set(tables)
    for a in tables:
        run = resolve(RunConfig().replace(**{**arms.ARMS[a], "loop.steps": 1200}))
        assert run.discretizer.scheme == "motion" and run.learner.tabular.step_size == "decay", a
        tab = run.learner.tabular
        assert tab.alpha_decay_steps == 1200 and tab.alpha_min < tab.alpha
    plain = RunConfig().replace(**{"learner.name": "tabular"})
    assert plain.discretizer.scheme == "danger" and plain.learner.tabular.step_size == "constant"
