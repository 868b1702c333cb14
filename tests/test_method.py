"""The method's parts that issue-level targets rest on: goal assignment, potential-based
formation shaping, the danger-aware state, and the live safety layer."""

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import assignment, features
from commq_mjx.config import CommunityConfig, ControlConfig, DiscretizerConfig, ScenarioConfig
from commq_mjx.env import CommqNavEnv
from tests.conftest import SMALL

KEY = jax.random.PRNGKey(0)


def test_assignment_never_travels_more_than_index_order_and_keeps_an_arrangement():
    rng = np.random.default_rng(0)
    starts = rng.uniform(0, 10, (200, 8, 2))
    places = rng.uniform(4, 14, (200, 8, 2))
    d = np.linalg.norm(starts[:, :, None] - places[:, None], axis=-1)
    perm = np.asarray(assignment.assign(jnp.asarray(d ** 2), guard=jnp.asarray(d)))
    assert all(sorted(p) == list(range(8)) for p in perm)  # a permutation in every block
    travel = np.take_along_axis(d, perm[..., None], -1)[..., 0].sum(-1)
    assert np.all(travel <= d[:, np.arange(8), np.arange(8)].sum(-1) + 1e-4)
    assert travel.mean() < 0.97 * d[:, np.arange(8), np.arange(8)].sum(-1).mean()
    # a shuffled grid moved as a whole: every robot takes the place of its own position
    grid = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0)), -1).reshape(-1, 2)
    shuffled = grid[rng.permutation(9)]
    dd = np.linalg.norm(shuffled[:, None] - (grid + [15.0, 4.0])[None], axis=-1)
    got = np.asarray(assignment.assign(jnp.asarray(dd ** 2)[None], guard=jnp.asarray(dd)[None]))[0]
    np.testing.assert_allclose(grid[got], shuffled)
    # padded blocks (inf) stay in place
    pad = np.full((1, 4, 4), np.inf)
    pad[0, :2, :2] = [[5.0, 1.0], [1.0, 5.0]]
    assert np.asarray(assignment.assign(jnp.asarray(pad)))[0].tolist() == [1, 0, 2, 3]


def test_reset_assigns_each_community_its_own_goal_places():
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off())
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(KEY, 16))
    w = s.info["world"]
    places = np.asarray(env.spec.places.goals)
    for b in range(16):
        for k in range(env.scenario.num_communities):
            m = np.asarray(env.spec.places.members[k])
            m = m[m >= 0]
            got = np.asarray(w.goal[b])[m]
            assert sorted(map(tuple, got.round(4))) == sorted(map(tuple, places[m].round(4)))
            np.testing.assert_allclose(got, places[m][np.asarray(w.rank[b])[m]], atol=1e-5)


def test_formation_shaping_changes_a_fixed_policy_return_by_the_boundary_terms_only():
    """Sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0) for the shaping term F = gamma Phi' - Phi:
    a fixed policy's discounted return with and without the formation term differs by exactly
    that (no robot arrives, so every robot stays active)."""
    gamma = 0.9
    env = CommqNavEnv(ScenarioConfig(**SMALL), CommunityConfig(lam=1.0), ControlConfig.off(), gamma=gamma)
    n = env.num_robots
    s = env.reset_to(KEY, jnp.stack([jnp.linspace(10, 40, n), jnp.full((n,), 25.0)], -1), jnp.zeros((n,)),
                     goal=jnp.full((n, 2), 2.0))
    step = jax.jit(env.step)
    acts = jax.random.randint(jax.random.PRNGKey(3), (40, n), 5, 15)
    phi0 = np.asarray(s.info["world"].potential).mean()
    shaped = disc = 0.0
    for t in range(40):
        s = step(s, acts[t])
        shaped += gamma ** t * float(s.metrics["reward/formation"])
        disc += gamma ** t * (float(s.metrics["reward/total"]) - float(s.metrics["reward/formation"]))
    boundary = gamma ** 40 * np.asarray(s.info["world"].potential).mean() - phi0
    assert abs(boundary) > 0.05  # the formation moved: the check is not trivially 0 = 0
    np.testing.assert_allclose(shaped, boundary, rtol=1e-4, atol=1e-5)
    assert not bool(jnp.any(s.info["world"].arrived))


def _percepts_of(env, pos, heading, labels, vel_cmd):
    """World after one step of the given (v, omega) commands from the given poses."""
    n = env.num_robots
    s = env.reset_to(KEY, jnp.asarray(pos), jnp.asarray(heading), goal=jnp.full((n, 2), 48.0),
                     task_labels=jnp.asarray(labels))
    return jax.jit(env.step)(s, jnp.asarray(vel_cmd, jnp.float32))


def test_danger_state_by_hand_closing_and_community():
    """Two robots 1.2 m apart on a line: closing when they drive at each other, not when they
    drive apart; same or other community. Digits and DQN features both say so."""
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(), discretizer=DiscretizerConfig())
    n = env.num_robots
    far = [[5.0 + 6 * i, 45.0] for i in range(n - 2)]
    pos = [[10.0, 25.0], [11.2, 25.0]] + far
    names = features.IND_FEATURES + features.COM_FEATURES
    sizes = features.digit_sizes(env.discretizer)
    for toward, same in ((True, True), (True, False), (False, True)):
        heading = [0.0, np.pi] if toward else [np.pi, 0.0]
        labels = [0, 0 if same else 1] + [0] * (n - 2)
        cmd = [[1.0, 0.0], [1.0, 0.0]] + [[0.0, 0.0]] * (n - 2)
        s = _percepts_of(env, pos, heading + [0.0] * (n - 2), labels, cmd)
        w = s.info["world"]
        idx, digits = int(w.state_index[0]), []
        for size in reversed(sizes):
            digits.append(idx % size)
            idx //= size
        cue, hazard = digits[0], digits[1]
        gap = float(np.linalg.norm(np.asarray(w.pos[0] - w.pos[1]))) - 0.6
        side = 0 if toward else 2  # dead ahead counts as ahead-left; apart: behind
        grade = 0 if gap < env.discretizer.close_gap else 1
        assert hazard == 7 + (side * 2 + grade) * 2 + (1 if toward else 0), (toward, same, hazard)
        assert (cue == 3) == (not same), (toward, same, cue)
        obs = np.asarray(s.obs)
        assert (obs[0, names.index("hazard_robot_closing")] > 0) == toward
        assert obs[0, names.index("hazard_robot_same_community")] == float(same)
        assert (int(w.state_index[3]) // sizes[-1]) % sizes[-2] == 0  # far from everyone: clear


def test_held_digit_says_when_the_filter_acts():
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(safety_filter=True))
    n = env.num_robots
    far = [[5.0 + 6 * i, 45.0] for i in range(n - 2)]
    pos = [[10.0, 25.0], [10.9, 25.0]] + far
    cmd = [[1.0, 0.0], [0.0, 0.0]] + [[0.0, 0.0]] * (n - 2)
    s = _percepts_of(env, pos, [0.0, np.pi] + [0.0] * (n - 2), [0, 1] + [0] * (n - 2), cmd)
    w = s.info["world"]
    assert bool(w.held[0]) and not bool(w.held[2])
    assert float(s.metrics["env/filter_interventions"]) >= 1 and float(s.metrics["env/filter_speed_cut"]) > 0
    sizes = features.digit_sizes(env.discretizer, held=True)
    assert sizes[3] == 2 and (int(w.state_index[0]) // sizes[4]) % 2 == 1
    assert (int(w.state_index[2]) // sizes[4]) % 2 == 0
