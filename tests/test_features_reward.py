"""Formula 1 (community aggregates, observation), Formula 2 (reward), permutation equivariance,
labels detected inside the jitted step, and aggregates that travel only over bridges."""

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import communication, features, metrics, reward
from commq_mjx.config import CommunityConfig
from commq_mjx.env import CommqNavEnv

KEY = jax.random.PRNGKey(0)


def test_formula1_segment_mean_by_hand():
    x = jnp.asarray([[0.0, 0.0], [2.0, 0.0], [10.0, 4.0], [7.0, 7.0]])
    labels = jnp.asarray([0, 0, 1, 3])
    mean, counts = communication.segment_mean(x, labels, 5)
    np.testing.assert_allclose(np.asarray(mean), [[1, 0], [10, 4], [0, 0], [7, 7], [0, 0]])
    np.testing.assert_allclose(np.asarray(counts), [2, 1, 0, 1, 0])  # empty communities give 0


def test_formula1_observation_by_hand(small):
    """Two robots of one community facing +x: the community part is their mean, egocentric."""
    env = small.env
    n = env.num_robots
    pos = jnp.asarray([[20.0, 20.0], [22.0, 20.0]] + [[5.0 + 4 * i, 45.0] for i in range(n - 2)])
    heading = jnp.asarray([0.0, jnp.pi / 2] + [0.0] * (n - 2))
    labels = jnp.asarray([0, 0] + [1] * (n - 2))
    goal = jnp.asarray([[30.0, 20.0], [22.0, 30.0]] + [[45.0, 45.0]] * (n - 2))
    s = small.reset_to(KEY, pos, heading, goal, labels)
    obs = np.asarray(s.obs)
    names = features.IND_FEATURES + features.COM_FEATURES
    o = lambda i, f: obs[i, names.index(f)]
    L = env.scenario.arena
    assert np.isclose(o(0, "goal_dist"), 10.0 / L) and np.isclose(o(0, "goal_cos"), 1.0)
    # centroid (21, 20): 1 m ahead of robot 0, and 1 m to the left of robot 1 (which faces +y)
    assert np.isclose(o(0, "centroid_dist"), 0.1) and np.isclose(o(0, "centroid_cos"), 1.0)
    assert np.isclose(o(1, "centroid_dist"), 0.1) and np.isclose(o(1, "centroid_sin"), 1.0)
    # community progress: mean goal distance (10 + 10) / 2 minus own 10 = 0
    assert np.isclose(o(0, "community_progress"), 0.0, atol=1e-6)
    baseline = CommqNavEnv(env.scenario, control=env.control, state="independent")
    # the independent state: x_i as above, zeros in x̄_c(i)'s place (one size for both, so the arms fuse)
    b = np.asarray(baseline.reset_to(KEY, pos, heading, goal, labels).obs)
    k = len(features.IND_FEATURES)
    assert baseline.observation_size == env.observation_size == len(names)
    np.testing.assert_array_equal(b[:, :k], obs[:, :k])
    assert np.all(b[:, k:] == 0.0) and np.any(obs[:, k:] != 0.0)
    assert baseline.num_states == env.num_states and baseline.lam == 0.0
    assert np.all(np.asarray(baseline.reset_to(KEY, pos, heading, goal, labels).info["world"].state_index)
                  % 4 == 0)  # the community cue, the last digit, is 0


def test_formula2_reward_by_hand():
    cfg = CommunityConfig(lam=0.5, w_progress=1.0, arrival_bonus=5.0, collision_penalty=2.0, overlap_penalty=0.1,
                          near_miss_penalty=0.2, near_miss_gap=0.5, obstacle_penalty=2.0, time_cost=0.01,
                          filter_penalty=0.1, w_formation=0.1, w_cohesion=0.05, cohesion_radius=6.0,
                          conflict_penalty=0.5, conflict_step_penalty=0.1)
    b = lambda *v: jnp.asarray(v)
    kw = dict(discount=0.9, prev_goal_dist=b(10.0, 5.0, 3.0), goal_dist=b(9.5, 5.2, 0.5),
              active=b(True, True, False), arrived_now=b(False, False, False),
              collision_onset=b(False, True, False), overlapping=b(False, True, False), near_gap=b(0.25, 0.0, 1.0),
              touching=b(True, False, False), filter_cut=b(0.5, 0.0, 0.0), prev_potential=b(-0.3, 0.0, 0.0),
              potential=b(-0.2, -0.1, 0.0), centroid_dist=b(8.0, 1.0, 0.0), conflict_onset=b(True, False, False),
              in_conflict=b(True, False, False))
    total, terms = reward.community_reward(cfg, cfg.lam, **kw)
    r0_ind = 0.5 - 0.2 * 0.5 - 2.0 - 0.01 - 0.1 * 0.5
    r0_com = (0.9 * -0.2 + 0.3) - 0.05 * 2.0 - 0.5 - 0.1
    r1_ind = -0.2 - 2.0 - 0.1 - 0.2 * 1.0 - 0.01
    r1_com = 0.9 * -0.1
    np.testing.assert_allclose(np.asarray(total), [r0_ind + 0.5 * r0_com, r1_ind + 0.5 * r1_com, 0.0], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(terms["community"]), [r0_com, r1_com, 0.0], rtol=1e-5, atol=1e-7)
    # arriving ends the potential (Phi = 0 after): the shaping pays back the deviation
    arrive = {**kw, "arrived_now": b(True, False, False)}
    np.testing.assert_allclose(float(reward.community_reward(cfg, cfg.lam, **arrive)[1]["formation"][0]), 0.3,
                               rtol=1e-6)
    # the per-step penalty form, and lambda = 0 (the community reward off)
    pen = CommunityConfig(formation_reward="penalty", w_formation=0.1)
    np.testing.assert_allclose(float(reward.community_reward(pen, 0.5, **kw)[1]["formation"][0]), -0.2, rtol=1e-6)
    total0, _ = reward.community_reward(cfg, 0.0, **kw)
    np.testing.assert_allclose(np.asarray(total0), [r0_ind, r1_ind, 0.0], rtol=1e-5)


def test_every_reward_term_is_logged(small):
    s = small.step(small.reset(KEY), jnp.full((small.env.num_robots,), 12, jnp.int32))
    for t in reward.IND_TERMS + reward.COM_TERMS + ("individual", "community", "total"):
        assert f"reward/{t}" in s.metrics
    np.testing.assert_allclose(float(s.metrics["reward/total"]), float(s.reward), rtol=1e-5)


def test_formation_error_by_hand():
    pos = jnp.asarray([[0.0, 0.0], [2.0, 0.0], [10.0, 10.0], [10.0, 13.0]])
    labels = jnp.asarray([0, 0, 1, 1])
    want = jnp.asarray([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    # community 0 exactly in formation; community 1 stretched by 0.5 m at each end
    err = float(metrics.formation_error(pos, labels, want, 2))
    assert np.isclose(err, (0.0 + 0.5) / 2)
    shifted = float(metrics.formation_error(pos + 7.0, labels, want, 2))
    assert np.isclose(shifted, err)  # invariant to translation


def test_permuting_robots_permutes_every_per_robot_output(small):
    env = small.env
    n = env.num_robots
    s0 = small.reset(jax.random.PRNGKey(4))
    pos, head, goal = s0.info["world"].pos, s0.info["world"].heading, s0.info["world"].goal
    labels, rank = s0.info["world"].task_labels, s0.info["world"].rank
    perm = jnp.asarray(np.random.default_rng(0).permutation(n))
    a = small.reset_to(KEY, pos, head, goal, labels, rank)
    b = small.reset_to(KEY, pos[perm], head[perm], goal[perm], labels[perm], rank[perm])
    acts = jax.random.randint(jax.random.PRNGKey(1), (5, n), 0, 15)
    for t in range(5):
        a = small.step(a, acts[t])
        b = small.step(b, acts[t][perm])
    for k in ("robot_reward", "state_index", "pos", "heading", "path_length", "labels"):
        np.testing.assert_allclose(np.asarray(getattr(b.info["world"], k)),
                                   np.asarray(getattr(a.info["world"], k))[np.asarray(perm)],
                                   atol=1e-5, err_msg=k)
    np.testing.assert_allclose(np.asarray(b.obs), np.asarray(a.obs)[np.asarray(perm)], atol=1e-5)
    np.testing.assert_allclose(float(b.reward), float(a.reward), rtol=1e-5)


def test_detected_labels_inside_jitted_vmapped_step_without_retracing(small_detected):
    j = small_detected
    env = j.env
    states = j.vreset(jax.random.split(KEY, 4))
    labels0 = np.asarray(states.info["world"].labels)
    # The two deployment regions are far apart: detection finds (at least) that split.
    assert all(len(set(lab[:3]) & set(lab[3:])) == 0 for lab in labels0)
    a = jnp.full((4, env.num_robots), 7, jnp.int32)
    states = j.vstep(states, a)
    size = j.vstep._cache_size()
    for _ in range(6):
        states = j.vstep(states, a)
    assert j.vstep._cache_size() == size
    assert float(jnp.min(states.metrics["env/modularity"])) > 0.0
    # robot order inside each assigned community keeps its detected community between detections
    assert (np.asarray(states.info["world"].labels)[:, :3] == labels0[:, :3]).mean() > 0.9


def test_aggregates_travel_only_over_bridges(small):
    env = small.env
    n = env.num_robots
    # Community 0 (robots 0-2) and community 1 (3-5) placed far apart: no bridge.
    far = jnp.asarray([[5.0, 5.0], [6.0, 5.0], [5.0, 6.0], [45.0, 45.0], [44.0, 45.0], [45.0, 44.0]])
    goal = far  # nobody moves
    s = small.reset_to(KEY, far, jnp.zeros((n,)), goal)
    stop = jnp.full((n,), 2, jnp.int32)
    for _ in range(25):
        s = small.step(s, stop)
    assert not bool(s.info["world"].exchange.valid[0, 1]) and not bool(s.info["world"].exchange.valid[1, 0])
    assert float(s.obs[0, len(features.IND_FEATURES) + features.COM_FEATURES.index("other_known")]) == 0.0
    # Move one robot of community 1 within range of community 0: a bridge forms and, at the next
    # exchange step, each side receives the other's centroid.
    near = far.at[3].set(jnp.asarray([9.0, 5.0]))
    s = small.reset_to(KEY, near, jnp.zeros((n,)), near)
    assert bool(s.info["world"].exchange.valid[0, 1]) and bool(s.info["world"].exchange.valid[1, 0])
    c1 = np.asarray(near[3:6]).mean(0)
    np.testing.assert_allclose(np.asarray(s.info["world"].exchange.centroid[0, 1]), c1, atol=1e-5)
