"""The 'motion' discretizer scheme (features._motion_state) on constructed percepts."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import features
from commq_mjx.config import DiscretizerConfig

MOTION = DiscretizerConfig(scheme="motion")


def percepts(n=1, **values):
    """Percepts of n robots: nothing near, goal 20 m ahead, at the formation place, standing still;
    `values` replace fields (each an array-like of n rows)."""
    base = dict(
        goal_ego=[[20.0, 0.0]], speed=[0.0], turn_rate=[0.0], obstacle_ego=[[9.0, 0.0]], obstacle_gap=[9.0],
        robot_ego=[[9.0, 0.0]], robot_gap=[9.0], robot_closing=[0.0], robot_same=[True], held=[False],
        centroid_ego=[[0.0, 0.0]], community_vel_ego=[[0.0, 0.0]], community_progress=[0.0],
        place_ego=[[0.0, 0.0]], other_known=[False], other_ego=[[0.0, 0.0]], other_radius=[0.0],
        other_vel_ego=[[0.0, 0.0]])
    rows = {k: np.repeat(np.asarray(v), n, axis=0) for k, v in base.items()}
    rows.update({k: np.asarray(v) for k, v in values.items()})
    return features.Percepts(**{k: jnp.asarray(v) for k, v in rows.items()})


def digits_of(idx, sizes):
    out = []
    for size in reversed(sizes):
        out.append(idx % size)
        idx = idx // size
    return out[::-1]


@pytest.mark.parametrize("held", [True, False])
def test_sizes_and_num_states(held):
    sizes = features.digit_sizes(MOTION, held)
    assert sizes == (8, 4, 3 + held, 3, 19, 6)  # the community digit in both states
    assert features.num_states(MOTION, held) == int(np.prod(sizes))


def test_every_digit_stays_in_range_on_random_percepts():
    rng = np.random.default_rng(0)
    n = 4000
    v2 = lambda scale: rng.normal(0, scale, (n, 2))
    p = percepts(n, goal_ego=v2(10), speed=rng.uniform(0, 1.2, n), turn_rate=rng.uniform(-1.2, 1.2, n),
                 obstacle_ego=v2(2), obstacle_gap=rng.uniform(0, 3, n), robot_ego=v2(2),
                 robot_gap=rng.uniform(-0.1, 3, n), robot_closing=rng.normal(0, 1, n),
                 robot_same=rng.random(n) < 0.5, held=rng.random(n) < 0.3, community_vel_ego=v2(1),
                 place_ego=v2(2), other_known=rng.random(n) < 0.5, other_ego=v2(5),
                 other_radius=rng.uniform(0, 3, n), other_vel_ego=v2(1))
    for community in (True, False):
        for held in (True, False):
            sizes = features.digit_sizes(MOTION, held)
            idx = np.asarray(features.discretize(p, MOTION, community, held))
            assert idx.min() >= 0 and idx.max() < features.num_states(MOTION, held)
            d = np.stack(digits_of(idx, sizes))
            # every value of every digit is reached; the community digit is 0 in the independent state
            assert [len(np.unique(row)) for row in d] == list(sizes[:-1]) + [sizes[-1] if community else 1]


def test_speed_and_turn_separate_what_danger_aliases():
    """Robots that differ only in their own speed, or only in their turn rate, share one
    'danger' state and get different 'motion' states, in the digit that says so."""
    danger = DiscretizerConfig()
    sizes = features.digit_sizes(MOTION, held=True)
    for field, values, expect in (("speed", [0.0, 0.5, 1.0], [0, 1, 2]), ("turn_rate", [-0.8, 0.0, 0.8], [0, 1, 2])):
        p = percepts(3, **{field: values})
        assert len(set(np.asarray(features.discretize(p, danger, True, True)).tolist())) == 1
        idx = np.asarray(features.discretize(p, MOTION, True, True))
        digit = 2 if field == "speed" else 3
        assert [digits_of(int(i), sizes)[digit] for i in idx] == expect
    held = np.asarray(features.discretize(percepts(2, speed=[1.0, 1.0], held=[False, True]), MOTION, True, True))
    assert [digits_of(int(i), sizes)[2] for i in held] == [2, 3]  # the filter's value replaces the speed


def test_robot_bearing_sectors():
    """A robot hazard 0.5 m away at bearings 30, 90, 150, 210, 270 and 330 degrees falls in sectors
    0-5 (near grade); 'danger' puts 30 and 90 degrees alike (ahead-left)."""
    deg = np.radians([30, 90, 150, 210, 270, 330])
    vec = 0.8 * np.stack([np.cos(deg), np.sin(deg)], -1)
    p = percepts(6, robot_ego=vec, robot_gap=[0.5] * 6)
    sizes = features.digit_sizes(MOTION, held=True)
    hazard = [digits_of(int(i), sizes)[4] for i in np.asarray(features.discretize(p, MOTION, True, True))]
    assert hazard == [7 + 2 * k + 1 for k in range(6)]
    danger = np.asarray(features.discretize(p, DiscretizerConfig(), True, True))
    assert danger[0] == danger[1]


def test_community_digit():
    """At the place with the community moving along my heading (0) or not (1); place ahead (2),
    behind (3); another community near that closes in (4) or moves away (5)."""
    p = percepts(6, community_vel_ego=[[0.8, 0], [0.0, 0], [0.8, 0], [0.8, 0], [0.8, 0], [0.8, 0]],
                 place_ego=[[0, 0], [0, 0], [3, 0], [-3, 0], [0, 0], [0, 0]],
                 other_known=[False] * 4 + [True] * 2, other_ego=[[0, 0]] * 4 + [[4.0, 0], [4.0, 0]],
                 other_radius=[0, 0, 0, 0, 2.0, 2.0], other_vel_ego=[[0, 0]] * 4 + [[-0.5, 0], [0.5, 0]])
    sizes = features.digit_sizes(MOTION, held=False)
    assert [digits_of(int(i), sizes)[-1] for i in np.asarray(features.discretize(p, MOTION, True, False))] \
        == [0, 1, 2, 3, 4, 5]


def test_own_motion_digits_switch_off():
    """No speed edges and no turn edge leave out the turn digit, and the speed digit unless the
    filter's value needs it; the index still covers exactly num_states."""
    cfg = dataclasses.replace(MOTION, speed_edges=(), turn_edge=None)
    assert features.digit_sizes(cfg, held=True) == (8, 4, 2, 19, 6)
    assert features.digit_sizes(cfg, held=False) == (8, 4, 19, 6)
    p = percepts(4, speed=[0.0, 1.0, 1.0, 1.0], turn_rate=[0.0, 0.0, 1.0, 1.0], held=[False, False, False, True])
    idx = np.asarray(features.discretize(p, cfg, True, True)).tolist()
    assert idx[0] == idx[1] == idx[2] != idx[3] and max(idx) < features.num_states(cfg, held=True)


@pytest.mark.parametrize("field,value", [("speed_edges", (0.75, 0.25)), ("speed_edges", (-1.0,)), ("turn_edge", 0.0),
                                         ("robot_sectors", 1), ("community_speed", -1.0)])
def test_bad_values_name_their_field(field, value):
    with pytest.raises(ValueError) as e:
        dataclasses.replace(MOTION, **{field: value})
    assert str(e.value).startswith(f"{field}=")


@pytest.mark.parametrize("item,message", [("turn_edge", "set='turn_edge' is invalid"),
                                          ("turn_edge=-1", "discretizer.turn_edge=-1.0 is invalid")])
def test_distill_set_names_the_bad_field(item, message):
    from commq_mjx.distill import distill_run

    with pytest.raises(ValueError) as e:
        distill_run("tests/data/run-v0.2", scheme="motion", fields=(item,))
    assert str(e.value).startswith(message)
