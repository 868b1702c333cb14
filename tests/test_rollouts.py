"""Learners that learn from rollouts: the loop at T = 1 is the per-step loop bit for bit,
λ-returns and GAE by hand, Q(λ) against value iteration, PQN and IPPO against a broken learner on
a known problem, and resume with T > 1."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import agents, driver, training
from commq_mjx.agents import dqn, tabular
from commq_mjx.agents.base import EnvShape, Observation, Transition, observation
from commq_mjx.agents.rollouts import gae, lambda_returns, trace_lambdas
from commq_mjx.config import resolve
from tests.conftest import learner_config, restore_final, rows, tiny_run, train_tiny

# ----------------------------------------------------------------------------- T = 1 is today's loop


def per_step_chunk(env, agent_update, act, num_worlds, chunk_len):
    """The training chunk as it was before rollouts: act, step, one-step update, pooled resets."""
    vstep = jax.vmap(jax.vmap(env.step))
    vreset = jax.vmap(jax.vmap(env.reset))
    split = lambda keys, n: jax.vmap(lambda k: jax.random.split(k, n))(keys)
    act, agent_update = training.per_seed(act), training.per_seed(agent_update)

    def one_step(c, pool):
        keys = split(c.key, 3)
        key, k_act = keys[:, 0], keys[:, 1]
        es = c.env
        a = act(c.agent, observation(es), k_act)
        nxt = vstep(es, a)
        nw = nxt.info["world"]
        active = ~es.info["world"].arrived
        agent_state = agent_update(c.agent, observation(es), a, nw.robot_reward, observation(nxt),
                                   nw.arrived & active, active)
        done = nxt.done > 0
        ret, length = c.ep_return + nxt.reward, c.ep_len + 1
        return c.replace(agent=agent_state, env=training._tree_where(done, pool, nxt), key=key,
                         ep_return=jnp.where(done, 0.0, ret), ep_len=jnp.where(done, 0, length),
                         env_steps=c.env_steps + 1), None

    def chunk(c):
        keys = split(c.key, 2)
        c = c.replace(key=keys[:, 0])
        pool = vreset(split(keys[:, 1], num_worlds))
        return jax.lax.scan(lambda cc, _: one_step(cc, pool), c, None, length=chunk_len)[0]

    return chunk


@pytest.mark.parametrize("agent_name", ["community", "dqn"])
def test_rollouts_of_one_step_are_the_per_step_loop_bit_for_bit(agent_name):
    """The rollout loop at T = 1 against the loop it replaced, calling the learners' one-step
    updates (Formula 3; the Double-DQN step) directly: two chunks, every leaf of the carry equal."""
    run = resolve(tiny_run(agent_name, **{"loop.num_worlds": 8, "loop.chunk": 20}))
    assert run.loop.rollout_steps == 1 and run.learner.td_lambda == 0
    env, agent = training.build(run)
    cfg = run.learner
    if agent_name == "community":
        one = lambda ts, o, a, r, o2, term, mask: tabular.update(cfg, ts, o.state, a, r, o2.state, term, mask)[0]
    else:
        one = lambda ts, o, a, r, o2, term, mask: dqn.update(cfg, ts, o.features, a, r, o2.features, term, mask,
                                                             env.num_actions)[0]
    old = jax.jit(per_step_chunk(env, one, lambda st, o, k: agent.act(st, o, k, False), 8, 20))
    new = jax.jit(lambda c: training.make_chunk(env, agent, 8, 20, rollout_steps=1)(c)[0])
    start = training.init_carry(env, agent, 8, training.seed_keys(0, 1))
    a, b = start, start
    for _ in range(2):
        a, b = old(a), new(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(b.env_steps) == 40 and int(jax.tree.leaves(b.agent)[-1][0]) == 40  # the learner's step count


@pytest.mark.parametrize("name,kw", [("dqn", {"hidden": (4,)}), ("pqn", {"hidden": (4,), "lr_decay_steps": 10}),
                                     ("ippo", {"hidden": (4,), "lr_decay_steps": 10}), ("tabular", {})])
def test_a_one_step_batch_without_its_t_axis_is_refused_at_trace_time(name, kw):
    """A (B, N) batch has no T axis: the DQN read B as T (its step counter moved by B per
    update). Every learner's update names the shape it takes; (B, 1, N) is one step."""
    b, n, d = 8, 2, 3
    spec = EnvShape(num_robots=n, num_actions=3, num_states=5, observation_size=d)
    agent = agents.make_agent(learner_config(name, **kw), spec)
    ts = agent.init(jax.random.PRNGKey(0))
    obs = Observation(jnp.zeros((b, n, d)), jnp.zeros((b, n), jnp.int32))
    zeros = jnp.zeros((b, n))
    extras = {"value": zeros, "log_prob": zeros} if name == "ippo" else {}
    flat = Transition(obs=obs, a=jnp.zeros((b, n), jnp.int32), r=zeros, next_obs=obs, terminal=zeros > 0,
                      mask=zeros == 0, last=zeros > 0, extras=extras)
    with pytest.raises(ValueError, match=r"a rollout is \(\.\.\., T, N\).*got r of shape \(8, 2\)"):
        jax.eval_shape(agent.update, ts, flat)
    one = jax.tree.map(lambda x: x[:, None], flat)
    new, _ = agent.update(ts, one)
    assert int(new.step) == int(ts.step) + 1
    with pytest.raises(ValueError, match=r"mask is \(8, 1\) where r is \(8, 1, 2\)"):
        agent.update(ts, one._replace(mask=one.mask[..., 0]))


# ----------------------------------------------------------------------------- returns by hand


def _chain_rollout():
    """One world, one robot, T = 4 on a 3-state chain 0 -> 1 -> 2: step 0 goes 0 -> 1; step 1
    goes 1 -> 2 and the time limit cuts the episode there (truncated, not arrived); the world
    restarts at 0; step 2 goes 0 -> 1; step 3 goes 1 -> 2 and arrives (terminal)."""
    s = jnp.array([0, 1, 0, 1])
    s2 = jnp.array([1, 2, 1, 2])
    r = jnp.array([1.0, 2.0, 3.0, 4.0])
    terminal = jnp.array([False, False, False, True])
    last = jnp.array([False, True, False, True])
    shape = lambda x: x[None, :, None]  # (B=1, T, N=1)
    feats = lambda x: jax.nn.one_hot(shape(x), 3)
    return Transition(obs=Observation(feats(s), shape(s)), a=shape(jnp.zeros(4, jnp.int32)), r=shape(r),
                      next_obs=Observation(feats(s2), shape(s2)), terminal=shape(terminal),
                      mask=shape(jnp.ones(4, bool)), last=shape(last))


def test_lambda_returns_and_gae_by_hand_on_a_chain_with_a_truncation_inside():
    """G_t = r_t + g [(1 - l_t) v_t + l_t G_{t+1}], the trace cut where the episode ends, the
    rollout's end bootstrapping, the arrival not."""
    g, lam = 0.9, 0.5
    r = jnp.array([1.0, 2.0, 3.0, 4.0])
    v = jnp.array([10.0, 20.0, 10.0, 20.0])  # value of the state after each step
    term = jnp.array([False, False, False, True])
    last = jnp.array([False, True, False, True])
    lam_t = trace_lambdas(last, lam)
    np.testing.assert_allclose(np.asarray(lam_t), [0.5, 0.0, 0.5, 0.0])
    G3 = 4.0  # arrival: no bootstrap
    G2 = 3.0 + g * (0.5 * 10.0 + 0.5 * G3)
    G1 = 2.0 + g * 20.0  # truncated: bootstraps from the state it was cut in, not from step 2's episode
    G0 = 1.0 + g * (0.5 * 10.0 + 0.5 * G1)
    np.testing.assert_allclose(np.asarray(lambda_returns(r, v, term, g, lam_t)), [G0, G1, G2, G3], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(lambda_returns(r, v, term, g, 0.0)),
                               [1 + g * 10, 2 + g * 20, 3 + g * 10, 4.0], rtol=1e-6)
    # the rollout's last step bootstraps even where the episode goes on
    open_end = lambda_returns(r, v, jnp.zeros(4, bool), g, trace_lambdas(jnp.zeros(4, bool), lam))
    assert float(open_end[3]) == pytest.approx(4.0 + g * 20.0)
    # GAE is the same recursion less the value of the state the step was taken in
    value = jnp.array([5.0, 10.0, 5.0, 10.0])
    adv, target = gae(r, value, v, term, g, lam_t)
    np.testing.assert_allclose(np.asarray(target), [G0, G1, G2, G3], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(adv), np.asarray(target - value), rtol=1e-6)
    # Watkins: an exploratory action at step 2 keeps step 1's trace from running into it
    keep = jnp.array([True, True, False, True])
    np.testing.assert_allclose(np.asarray(trace_lambdas(jnp.zeros(4, bool), lam, keep)), [0.5, 0.0, 0.5, 0.0])


def test_the_tabular_and_actor_critic_targets_are_those_returns():
    """The learners' own wiring on the hand-made chain rollout (tables of known values)."""
    tr = _chain_rollout()
    g, lam = 0.9, 0.5
    cfg = dataclasses.replace(learner_config(gamma=g, trace="peng"), td_lambda=lam)
    ts = tabular.init(cfg, 3, 2, 1)
    ts = ts.replace(q=ts.q.at[0, 1].set(jnp.array([10.0, 0.0])).at[0, 2].set(jnp.array([0.0, 20.0])))
    G3, G1 = 4.0, 2.0 + g * 20.0
    G2 = 3.0 + g * (0.5 * 10.0 + 0.5 * G3)
    G0 = 1.0 + g * (0.5 * 10.0 + 0.5 * G1)
    np.testing.assert_allclose(np.asarray(tabular.lambda_targets(cfg, ts, tr))[0, :, 0], [G0, G1, G2, G3], rtol=1e-6)
    # Watkins's: action 0 is greedy in state 1 (Q = 10 > 0) and in state 0 (a tie, first max): no cut
    watkins = dataclasses.replace(cfg, tabular=dataclasses.replace(cfg.tabular, trace="watkins"))
    np.testing.assert_allclose(np.asarray(tabular.lambda_targets(watkins, ts, tr))[0, :, 0], [G0, G1, G2, G3],
                               rtol=1e-6)
    explored = tr._replace(a=tr.a.at[0, 2, 0].set(1))  # step 2 takes the other action in state 0
    G0w = 1.0 + g * (0.5 * 10.0 + 0.5 * G1)  # step 0's trace runs into step 1 (greedy) as before
    G2w = 3.0 + g * (0.5 * 10.0 + 0.5 * G3)
    np.testing.assert_allclose(np.asarray(tabular.lambda_targets(watkins, ts, explored))[0, :, 0],
                               [G0w, G1, G2w, G3], rtol=1e-6)
    explored = tr._replace(a=tr.a.at[0, 1, 0].set(1))  # step 1 explores: step 0 bootstraps
    np.testing.assert_allclose(float(tabular.lambda_targets(watkins, ts, explored)[0, 0, 0]), 1.0 + g * 10.0,
                               rtol=1e-6)


def test_lambda_zero_is_formula_3():
    """λ = 0 over a rollout of T steps: T Formula-3 steps in order, each toward r + γ max Q(s')
    of the table the rollout acted with; T = 1: `tabular.update`, the one-step learner itself,
    bit for bit."""
    cfg = dataclasses.replace(learner_config(alpha=0.3, gamma=0.9), td_lambda=0.0)
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    b, t, n, s_n, a_n = 4, 3, 2, 5, 3
    ts = tabular.init(cfg, s_n, a_n, n)
    ts = ts.replace(q=jax.random.normal(k[0], ts.q.shape))
    s = jax.random.randint(k[1], (b, t, n), 0, s_n)
    s2 = jax.random.randint(k[2], (b, t, n), 0, s_n)
    a = jax.random.randint(k[3], (b, t, n), 0, a_n)
    r = jax.random.normal(k[4], (b, t, n))
    term = jax.random.uniform(k[5], (b, t, n)) < 0.2
    mask = jnp.ones((b, t, n), bool).at[0, 1, 0].set(False)
    z = jnp.zeros((b, t, n, 1))
    tr = Transition(obs=Observation(z, s), a=a, r=r, next_obs=Observation(z, s2), terminal=term, mask=mask,
                    last=jnp.zeros((b, t, n), bool))
    got, _ = tabular.update_rollout(cfg, ts, tr)
    want = ts
    for i in range(t):
        target = tabular.td_targets(cfg, ts, r[:, i], s2[:, i], term[:, i])
        want, _ = tabular.step_toward(cfg, want, s[:, i], a[:, i], target, mask[:, i])
    # (the scan is one XLA program, the reference T eager steps: equal to float rounding)
    np.testing.assert_allclose(np.asarray(got.q), np.asarray(want.q), rtol=1e-6, atol=1e-7)
    assert int(got.step) == t
    one, _ = tabular.update_rollout(cfg, ts, jax.tree.map(lambda x: x[:, :1], tr))
    ref, _ = tabular.update(cfg, ts, s[:, 0], a[:, 0], r[:, 0], s2[:, 0], term[:, 0], mask[:, 0])
    np.testing.assert_array_equal(np.asarray(one.q), np.asarray(ref.q))


def random_mdp(key, states=6, actions=3, gamma=0.9):
    """A deterministic random MDP with one absorbing goal (the last state) and Q* by value iteration."""
    k1, k2 = jax.random.split(key)
    nxt = np.asarray(jax.random.randint(k1, (states, actions), 0, states))
    rew = np.asarray(jax.random.uniform(k2, (states, actions), minval=-1.0, maxval=1.0))
    term = nxt == states - 1
    q = np.zeros((states, actions))
    for _ in range(3000):
        q = rew + gamma * np.where(term, 0.0, q.max(1)[nxt])
    return nxt, rew, term, q


def mdp_rollout(key, q, nxt, rew, term, eps, b=64, t=12):
    """A rollout (B, T, 1) of epsilon-greedy behaviour on the MDP from random starts; a world
    restarts at a random non-goal state after reaching the goal."""
    n_s, n_a = q.shape

    def step(s, k):
        k1, k2, k3 = jax.random.split(k, 3)
        greedy = jnp.argmax(q[s], -1)
        a = jnp.where(jax.random.uniform(k1, s.shape) < eps, jax.random.randint(k2, s.shape, 0, n_a), greedy)
        s2, r, done = nxt[s, a], rew[s, a], term[s, a]
        restart = jax.random.randint(k3, s.shape, 0, n_s - 1)
        return jnp.where(done, restart, s2), (s, a, r, s2, done)

    k0, k1 = jax.random.split(key)
    _, (s, a, r, s2, done) = jax.lax.scan(step, jax.random.randint(k0, (b,), 0, n_s - 1), jax.random.split(k1, t))
    lay = lambda x: jnp.moveaxis(x, 0, 1)[..., None]  # (T, B) -> (B, T, 1)
    z = jnp.zeros((b, t, 1, 1))
    return Transition(obs=Observation(z, lay(s)), a=lay(a), r=lay(r), next_obs=Observation(z, lay(s2)),
                      terminal=lay(done), mask=jnp.ones((b, t, 1), bool), last=lay(done))


def test_watkins_q_lambda_keeps_value_iteration_as_its_fixed_point_and_converges_to_it():
    nxt, rew, term, q_star = random_mdp(jax.random.PRNGKey(3))
    nxt_j, rew_j, term_j = map(jnp.asarray, (nxt, rew, term))
    base = learner_config(alpha=0.2, gamma=0.9)
    watkins = dataclasses.replace(base, td_lambda=0.9)
    peng = dataclasses.replace(watkins, tabular=dataclasses.replace(base.tabular, trace="peng"))
    ts = tabular.init(watkins, *q_star.shape, 1)
    at_star = ts.replace(q=jnp.asarray(q_star, jnp.float32)[None])
    tr = mdp_rollout(jax.random.PRNGKey(4), at_star.q[0], nxt_j, rew_j, term_j, eps=0.5)
    moved = lambda cfg: float(jnp.abs(tabular.update_rollout(cfg, at_star, tr)[0].q - at_star.q).max())
    assert moved(watkins) < 1e-4  # Q* is Watkins's fixed point, whatever the exploration
    assert moved(peng) > 1e-2  # Peng's follows the exploring policy's values instead

    @jax.jit
    def learn(ts, key):
        def body(ts, k):
            return tabular.update_rollout(watkins, ts, mdp_rollout(k, ts.q[0], nxt_j, rew_j, term_j, eps=0.3))[0], None
        return jax.lax.scan(body, ts, jax.random.split(key, 400))[0]

    q = np.asarray(learn(ts, jax.random.PRNGKey(5)).q[0])
    reach = np.zeros(len(q_star), bool)  # the states the behaviour visits (all but the goal)
    reach[: len(q_star) - 1] = True
    np.testing.assert_allclose(q[reach], q_star[reach], atol=2e-2)


# ----------------------------------------------------------------------------- a known problem


class Corridor:
    """N robots each on its own corridor of L cells, starting at cell 0; actions left, stay,
    right; -0.01 a step and +1 on reaching cell L - 1 (arrival, terminal: the robot parks); the
    world ends when every robot is in or after `limit` steps (truncation). Observation: one-hot
    cell; tabular state: the cell."""

    def __init__(self, length=8, robots=2, limit=30):
        self.length, self.n, self.limit = length, robots, limit

    def reset(self):
        return {"pos": jnp.zeros(self.n, jnp.int32), "arrived": jnp.zeros(self.n, bool), "t": jnp.zeros((), jnp.int32)}

    def obs(self, st):
        return Observation(jax.nn.one_hot(st["pos"], self.length), st["pos"])

    def step(self, st, a):
        pos = jnp.where(st["arrived"], st["pos"], jnp.clip(st["pos"] + a - 1, 0, self.length - 1))
        now = (pos == self.length - 1) & ~st["arrived"]
        arrived = st["arrived"] | now
        r = jnp.where(st["arrived"], 0.0, -0.01 + now.astype(jnp.float32))
        t = st["t"] + 1
        return {"pos": pos, "arrived": arrived, "t": t}, r, now, jnp.all(arrived) | (t >= self.limit)


def train_on_corridor(agent, steps_per_rollout, rollouts, worlds=32, env=None, seed=0):
    """The agent trained by its own explore/act and update on the corridor; returns its state."""
    env = env or Corridor()
    explore = agent.explore or (lambda st, o, k: (agent.act(st, o, k, False), {}))

    def one_step(c, k):
        ts, st = c
        o = jax.vmap(env.obs)(st)
        a, extras = explore(ts, o, k)
        st2, r, now, done = jax.vmap(env.step)(st, a)
        tr = Transition(obs=o, a=a, r=r, next_obs=jax.vmap(env.obs)(st2), terminal=now, mask=~st["arrived"],
                        last=jnp.broadcast_to(done[:, None], now.shape), extras=extras)
        fresh = jax.vmap(lambda _: env.reset())(jnp.arange(worlds))
        st2 = jax.tree.map(lambda f, x: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), f, x), fresh, st2)
        return (ts, st2), tr

    def rollout(c, k):
        c, trs = jax.lax.scan(one_step, c, jax.random.split(k, steps_per_rollout))
        ts, m = agent.update(c[0], jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), trs))
        return (ts, c[1]), None

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        st = jax.vmap(lambda _: env.reset())(jnp.arange(worlds))
        return jax.lax.scan(rollout, (agent.init(k0), st), jax.random.split(k1, rollouts))[0][0]

    return run(jax.random.PRNGKey(seed))


def greedy_arrival(agent, ts, env=None):
    """Share of robots a greedy episode brings to the end of the corridor within its limit."""
    env = env or Corridor()
    st = env.reset()
    for _ in range(env.limit):
        st, *_ = env.step(st, agent.act(ts, env.obs(st), jax.random.PRNGKey(0), True))
    return float(jnp.mean(st["arrived"]))


@pytest.mark.parametrize("name,kw", [
    ("pqn", {"hidden": (64, 64), "lr": 1e-3, "epochs": 2, "minibatches": 2, "lr_decay_steps": 400}),
    ("ippo", {"hidden": (32,), "lr": 3e-3, "epochs": 4, "minibatches": 2, "lr_decay_steps": 800, "ent_coef": 0.01}),
])
def test_pqn_and_ippo_learn_the_corridor_and_a_broken_learner_does_not(name, kw):
    env = Corridor()
    cfg = dataclasses.replace(learner_config(name, gamma=0.97, eps_decay_steps=600, **kw), td_lambda=0.8)
    spec = EnvShape(num_robots=env.n, num_actions=3, num_states=env.length, observation_size=env.length)
    agent = agents.make_agent(cfg, spec)
    trained = greedy_arrival(agent, train_on_corridor(agent, 10, 100))
    broken = agent._replace(update=lambda ts, tr: (ts, {}))
    untrained = greedy_arrival(broken, train_on_corridor(broken, 10, 100))
    print(f"\n{name}: greedy arrival trained {trained:.2f}, broken {untrained:.2f}")
    assert trained == 1.0 and untrained < 0.5


# ----------------------------------------------------------------------------- resume, T > 1


def test_resume_with_rollouts_equals_an_uninterrupted_run(tmp_path):
    kw = {"learner.name": "pqn", "learner.pqn.hidden": (16,), "learner.pqn.lr_decay_steps": 64,
          "loop.rollout_steps": 25, "loop.chunk": 50}
    full, _ = train_tiny(tmp_path / "full", "community", **kw)
    part, _ = train_tiny(tmp_path / "part", "community", **{**kw, "loop.steps": 100})
    driver.train(part.replace(**{"loop.steps": 200}), str(tmp_path / "part"), resume=True, progress=False)
    a, _ = restore_final(full, tmp_path / "full")
    b, meta = restore_final(full, tmp_path / "part")
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert rows(tmp_path / "full") == rows(tmp_path / "part")
    assert meta["run"]["loop"]["rollout_steps"] == 25 and meta["run"]["learner"]["td_lambda"] == 0.65
