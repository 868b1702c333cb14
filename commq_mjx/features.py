"""Formula 1: community aggregates by segment means, the egocentric state s_i = [x_i, x̄_c(i)],
formation places, and the discretizer that turns s_i into a Q-table index.

x_j, the per-robot quantity averaged in Formula 1, is (position, world velocity, distance to
goal); x̄_c is its mean over community c. The observation expresses both in robot i's own frame.
Community ids are integers in [0, num_labels): num_labels is the label capacity (the number of
task communities, or N when communities are detected).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from commq_mjx.communication import segment_mean
from commq_mjx.config import DiscretizerConfig
from commq_mjx.layout import formation_places
from commq_mjx.layout import rotate as _rotate


def rotate(v: jax.Array, angle: jax.Array) -> jax.Array:
    return _rotate(v, angle, jnp)


def rank_in_community(labels: jax.Array) -> jax.Array:
    """Index of each robot among the members of its community, in robot order."""
    same = labels[:, None] == labels[None, :]
    earlier = jnp.tril(jnp.ones_like(same), -1)
    return jnp.sum(same & earlier, axis=1).astype(jnp.int32)


def desired_offsets(labels: jax.Array, rank: jax.Array, community_heading: jax.Array, shape: str,
                    spacing: float, num_labels: int) -> jax.Array:
    """d_i* (N, 2): each robot's place relative to its community centroid, world frame.

    `rank` (N,) is each robot's place number in its community. Places are the shape's places
    centred on their mean (so the desired places' centroid is the community centroid) and turned
    to the community's heading (S,).
    """
    sizes = jax.ops.segment_sum(jnp.ones_like(labels, jnp.float32), labels, num_labels)
    raw = formation_places(shape, rank, sizes[labels], spacing, jnp)
    mean, _ = segment_mean(raw, labels, num_labels)
    return rotate(raw - mean[labels], community_heading[labels])


# ---------------------------------------------------------------------------- observation

IND_FEATURES = (
    "goal_dist", "goal_cos", "goal_sin", "speed", "turn_rate",
    "hazard_obstacle_dist", "hazard_obstacle_cos", "hazard_obstacle_sin",
    "hazard_robot_dist", "hazard_robot_cos", "hazard_robot_sin", "hazard_robot_closing", "held",
)
COM_FEATURES = (
    "centroid_dist", "centroid_cos", "centroid_sin", "community_vel_fwd", "community_vel_left",
    "community_progress", "place_fwd", "place_left",
    "other_known", "other_dist", "other_cos", "other_sin", "other_vel_fwd", "other_vel_left",
    "hazard_robot_same_community",
)
SENSE_RANGE = 10.0  # metres at which obstacle/robot distances saturate in the observation


def _dist_dir(vec_ego: jax.Array) -> tuple[jax.Array, jax.Array]:
    d = jnp.linalg.norm(vec_ego + 1e-12, axis=-1)
    return d, vec_ego / jnp.maximum(d, 1e-6)[..., None]


@dataclasses.dataclass(frozen=True)
class Percepts:
    """Per-robot quantities the observation and the discretizer read (all (N, ...))."""

    goal_ego: jax.Array  # (N, 2) goal in robot frame
    speed: jax.Array
    turn_rate: jax.Array
    obstacle_ego: jax.Array  # (N, 2) nearest obstacle/wall surface point, robot frame
    obstacle_gap: jax.Array  # (N,) clearance to it (surface to robot surface)
    robot_ego: jax.Array  # (N, 2) nearest other robot, robot frame
    robot_gap: jax.Array  # (N,) surface-to-surface gap to it
    robot_closing: jax.Array  # (N,) m/s at which it closes in (relative speed along the line; < 0 apart)
    robot_same: jax.Array  # (N,) bool: it belongs to my community
    held: jax.Array  # (N,) bool: the safety filter changed my command at the last step
    centroid_ego: jax.Array  # (N, 2)
    community_vel_ego: jax.Array  # (N, 2)
    community_progress: jax.Array  # (N,) mean community goal distance minus own
    place_ego: jax.Array  # (N, 2) vector to the robot's formation place
    other_known: jax.Array  # (N,) bool: an aggregate of another community has arrived
    other_ego: jax.Array  # (N, 2) nearest known other community's centroid
    other_radius: jax.Array  # (N,)
    other_vel_ego: jax.Array  # (N, 2) its velocity relative to the robot


jax.tree_util.register_dataclass(Percepts, data_fields=[f.name for f in dataclasses.fields(Percepts)],
                                 meta_fields=[])


def observation(p: Percepts, arena_size: float, max_speed: float, max_turn_rate: float,
                community) -> jax.Array:
    """s_i = [x_i, x̄_c(i)] as a float vector per robot (N, D). The independent state
    (`community` False; a traced () bool in a fused program) has zeros in x̄_c(i)'s place: one
    size for both states, so a learner's community and independent arms share every shape."""
    gd, gdir = _dist_dir(p.goal_ego)
    od, odir = _dist_dir(p.obstacle_ego)
    rd, rdir = _dist_dir(p.robot_ego)
    sat = lambda g: jnp.clip(g, 0.0, SENSE_RANGE)[:, None] / SENSE_RANGE
    ind = jnp.concatenate([
        (gd / arena_size)[:, None], gdir, (p.speed / max_speed)[:, None],
        (p.turn_rate / max_turn_rate)[:, None],
        sat(p.obstacle_gap), odir, sat(p.robot_gap), rdir,
        jnp.clip(p.robot_closing / (2 * max_speed), -1.0, 1.0)[:, None], p.held.astype(jnp.float32)[:, None],
    ], axis=-1)
    cd, cdir = _dist_dir(p.centroid_ego)
    xd, xdir = _dist_dir(p.other_ego)
    known = p.other_known.astype(jnp.float32)[:, None]
    com = jnp.concatenate([
        sat(cd), cdir, p.community_vel_ego / max_speed, (p.community_progress / arena_size)[:, None],
        jnp.clip(p.place_ego / SENSE_RANGE, -1.0, 1.0),
        known, known * (xd / arena_size)[:, None], known * xdir, known * p.other_vel_ego / max_speed,
        p.robot_same.astype(jnp.float32)[:, None],
    ], axis=-1)
    return jnp.concatenate([ind, jnp.where(community, com, 0.0)], axis=-1)


def observation_size() -> int:
    """Both states' length: x_i, then x̄_c(i) (zeros in the independent state)."""
    return len(IND_FEATURES) + len(COM_FEATURES)


# ---------------------------------------------------------------------------- discretizer


def digit_sizes(cfg: DiscretizerConfig, held: bool = False) -> tuple[int, ...]:
    """Sizes of the state's digits (see `discretize`); `held` adds the filter digit. The
    community digits are there in both states (0 in the independent one)."""
    if cfg.scheme == "motion":
        return _motion_sizes(cfg, held)
    goal = (cfg.goal_sectors, len(cfg.goal_dist_edges) + 1)
    if cfg.scheme == "basic":
        return goal + (4,) + (5, 3)
    return goal + (HAZARD_VALUES,) + ((2,) if held else ()) + (4,)


HAZARD_VALUES = 1 + 3 * 2 + 3 * 2 * 2  # clear; obstacle side x grade; robot side x grade x closing


def num_states(cfg: DiscretizerConfig, held: bool = False) -> int:
    n = 1
    for s in digit_sizes(cfg, held):
        n *= s
    return n


def _side(vec_ego: jax.Array) -> jax.Array:
    """0 ahead-left, 1 ahead-right, 2 behind."""
    return jnp.where(vec_ego[:, 0] < 0, 2, jnp.where(vec_ego[:, 1] >= 0, 0, 1))


def discretize(p: Percepts, cfg: DiscretizerConfig, community, held: bool = False) -> jax.Array:
    """State index (N,) int32 in [0, num_states): the digits, most significant first. In the
    independent state (`community` False, or a traced () bool) the community digits are 0: the
    table has the community state's size, of which the independent learner visits a slice.

    Both schemes begin with the goal: its bearing in `goal_sectors` sectors centred on straight
    ahead, and its distance in bins split at `goal_dist_edges` metres.

    'danger' (default), then:
      hazard (19 values): 0 when no obstacle, wall or robot is within `hazard_gap` (surface
        gap); else for the nearest one its side (ahead-left, ahead-right, behind) x its grade
        (close: gap < `close_gap`, near) and, for a robot, whether it is closing in (relative
        speed along the line > `closing_speed`): 1-6 obstacle or wall, 7-18 robot;
      held (2 values, only when the safety filter is on): the filter changed my command;
      community cue (4 values; 0 in the independent state): 0 at my formation place (within
        `place_tolerance`) and nothing of another community near; 1 my place is ahead of me;
        2 it is beside or behind me; 3 another community is near (a known community within its
        radius + `alert_margin`) or the nearest robot hazard is not of my community.
    'basic', then: hazard side (0 clear, 1 ahead-left, 2 ahead-right, 3 behind); community state:
      formation place (0 at it, else sector 1 ahead, 2 left, 3 behind, 4 right) x other community
      (0 none near, 1 on the left, 2 on the right).
    'motion': see `_motion_state`.
    """
    if cfg.scheme == "motion":
        return _motion_state(p, cfg, community, held)
    bearing = jnp.arctan2(p.goal_ego[:, 1], p.goal_ego[:, 0])
    width = 2 * jnp.pi / cfg.goal_sectors
    sector = jnp.mod(jnp.round(bearing / width), cfg.goal_sectors).astype(jnp.int32)
    gdist = jnp.linalg.norm(p.goal_ego, axis=-1)
    dbin = jnp.searchsorted(jnp.asarray(cfg.goal_dist_edges), gdist).astype(jnp.int32)
    use_robot = p.robot_gap < p.obstacle_gap
    hz_vec = jnp.where(use_robot[:, None], p.robot_ego, p.obstacle_ego)
    hz_gap = jnp.minimum(p.robot_gap, p.obstacle_gap)
    hazardous = hz_gap < cfg.hazard_gap
    od = jnp.linalg.norm(p.other_ego, axis=-1)
    other_near = p.other_known & (od < p.other_radius + cfg.alert_margin)
    digits = [sector, dbin]
    if cfg.scheme == "basic":
        digits.append(jnp.where(hazardous, 1 + _side(hz_vec), 0))
        pd = jnp.linalg.norm(p.place_ego, axis=-1)
        pa = jnp.arctan2(p.place_ego[:, 1], p.place_ego[:, 0])
        psec = jnp.mod(jnp.round(pa / (jnp.pi / 2)), 4).astype(jnp.int32)
        digits.append(jnp.where(community & (pd >= cfg.place_tolerance), 1 + psec, 0))
        digits.append(jnp.where(community & other_near, jnp.where(p.other_ego[:, 1] >= 0, 1, 2), 0))
    else:
        grade = (hz_gap >= cfg.close_gap).astype(jnp.int32)
        closing = (p.robot_closing > cfg.closing_speed).astype(jnp.int32)
        side = _side(hz_vec)
        hazard = jnp.where(use_robot, 7 + (side * 2 + grade) * 2 + closing, 1 + side * 2 + grade)
        digits.append(jnp.where(hazardous, hazard, 0))
        if held:
            digits.append(p.held.astype(jnp.int32))
        at_place = jnp.linalg.norm(p.place_ego, axis=-1) < cfg.place_tolerance
        cue = jnp.where(at_place, 0, jnp.where(p.place_ego[:, 0] > 0.5 * cfg.place_tolerance, 1, 2))
        other_hazard = hazardous & use_robot & ~p.robot_same
        digits.append(jnp.where(community, jnp.where(other_near | other_hazard, 3, cue), 0))
    idx = jnp.zeros_like(sector)
    for d, size in zip(digits, digit_sizes(cfg, held)):
        idx = idx * size + d.astype(jnp.int32)
    return jnp.clip(idx, 0, num_states(cfg, held) - 1)


# ---------------------------------------------------------------------------- the 'motion' scheme
# Distilling a policy that solves the task into 'danger' showed the robot's own motion, the
# nearest robot's bearing and the communities' velocities separate its actions inside one state
# (docs/TABULAR.md); 'motion' adds them in Formula 1's shape [x_i, x̄_c].

MOTION_TURNS = 3  # right, straight, left
MOTION_COMMUNITY = 6


def _motion_sizes(cfg: DiscretizerConfig, held: bool) -> tuple[int, ...]:
    return tuple(n for n in _motion_all_sizes(cfg, held) if n > 1)


def _motion_all_sizes(cfg: DiscretizerConfig, held: bool) -> tuple[int, ...]:
    """Every digit's size, 1 for one switched off (`_motion_sizes` leaves those out)."""
    speed = len(cfg.speed_edges) + 1 + (1 if held else 0)
    turn = 1 if cfg.turn_edge is None else MOTION_TURNS
    hazard = 1 + 3 * 2 + cfg.robot_sectors * 2
    return ((cfg.goal_sectors, len(cfg.goal_dist_edges) + 1, speed, turn, hazard)
            + (MOTION_COMMUNITY,))


def _motion_state(p: Percepts, cfg: DiscretizerConfig, community, held: bool) -> jax.Array:
    """'motion' state index (N,), digits most significant first:

    goal bearing sector and distance bin (as 'danger');
    speed: own speed binned at `speed_edges` (none: one value); with the filter on, one more
      value for "the filter changed my command" (the speed is then the filter's, not the robot's
      choice); left out when it has one value;
    turn (only with `turn_edge`): 0 right (turn rate < -`turn_edge`), 1 straight, 2 left;
    hazard (1 + 6 + 2 x robot_sectors values): 0 clear (nothing within `hazard_gap`); 1-6 an
      obstacle or wall: side (ahead-left, ahead-right, behind) x grade (close, near); from 7 a
      robot: its bearing sector x grade;
    community (0 in the independent state): 0 at my place and the community moves along my heading
      (its mean velocity's component > `community_speed`); 1 at my place, it does not; 2 my place
      is ahead; 3 beside or behind; 4 another community is near (as 'danger') or the nearest
      robot hazard is of another community, and it closes in (relative speed along the line >
      `closing_speed`); 5 the same, not closing in.
    """
    bearing = jnp.arctan2(p.goal_ego[:, 1], p.goal_ego[:, 0])
    sector = jnp.mod(jnp.round(bearing / (2 * jnp.pi / cfg.goal_sectors)), cfg.goal_sectors).astype(jnp.int32)
    dbin = jnp.searchsorted(jnp.asarray(cfg.goal_dist_edges), jnp.linalg.norm(p.goal_ego, axis=-1))
    speed = jnp.searchsorted(jnp.asarray(cfg.speed_edges), p.speed, side="right")
    if held:
        speed = jnp.where(p.held, len(cfg.speed_edges) + 1, speed)
    edge = 0.0 if cfg.turn_edge is None else cfg.turn_edge
    turn = jnp.where(p.turn_rate < -edge, 0, jnp.where(p.turn_rate > edge, 2, 1))
    use_robot = p.robot_gap < p.obstacle_gap
    hz_gap = jnp.minimum(p.robot_gap, p.obstacle_gap)
    hazardous = hz_gap < cfg.hazard_gap
    grade = (hz_gap >= cfg.close_gap).astype(jnp.int32)
    rb = jnp.mod(jnp.arctan2(p.robot_ego[:, 1], p.robot_ego[:, 0]), 2 * jnp.pi)
    rsec = jnp.minimum(jnp.floor(rb / (2 * jnp.pi / cfg.robot_sectors)).astype(jnp.int32), cfg.robot_sectors - 1)
    hazard = jnp.where(use_robot, 7 + rsec * 2 + grade, 1 + _side(p.obstacle_ego) * 2 + grade)
    digits = [sector, dbin, speed, turn, jnp.where(hazardous, hazard, 0)]
    # the community digit, 0 in the independent state
    od = jnp.linalg.norm(p.other_ego, axis=-1)
    other_near = p.other_known & (od < p.other_radius + cfg.alert_margin)
    other_closing = -jnp.sum(p.other_ego * p.other_vel_ego, -1) / jnp.maximum(od, 1e-6) > cfg.closing_speed
    other_hazard = hazardous & use_robot & ~p.robot_same
    approach = (other_near & other_closing) | (other_hazard & (p.robot_closing > cfg.closing_speed))
    at_place = jnp.linalg.norm(p.place_ego, axis=-1) < cfg.place_tolerance
    moving = p.community_vel_ego[:, 0] > cfg.community_speed
    cue = jnp.where(at_place, jnp.where(moving, 0, 1),
                    jnp.where(p.place_ego[:, 0] > 0.5 * cfg.place_tolerance, 2, 3))
    digits.append(jnp.where(community, jnp.where(other_near | other_hazard, jnp.where(approach, 4, 5), cue), 0))
    idx = jnp.zeros_like(sector)
    for d, size in zip(digits, _motion_all_sizes(cfg, held)):
        if size > 1:
            idx = idx * size + jnp.clip(d.astype(jnp.int32), 0, size - 1)
    return idx
