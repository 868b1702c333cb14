"""Decisions to unicycle commands, and commands to actuator targets.

The discrete action set is speed level x turn level (section 4's "direction selection, speed
level adjustment"):

  index a = 5 * speed_level + turn_level,  speed_level in {0, 1, 2}, turn_level in {0..4}
  v     = SPEED_LEVELS[speed_level] * max_speed      SPEED_LEVELS = (0, 0.5, 1)
  omega = TURN_LEVELS[turn_level] * max_turn_rate    TURN_LEVELS  = (-1, -0.5, 0, 0.5, 1)

so action 2 (v = 0, omega = 0) is stop, actions 0-4 turn on the spot, 12 is full speed straight
ahead and 10 / 14 are full speed hard right / hard left.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from commq_mjx.neighbors import Candidates, all_pairs, all_pairs_of, argmin_last, take

SPEED_LEVELS = (0.0, 0.5, 1.0)
TURN_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
NUM_ACTIONS = len(SPEED_LEVELS) * len(TURN_LEVELS)
STOP_ACTION = TURN_LEVELS.index(0.0)


def action_table(max_speed: float, max_turn_rate: float) -> jax.Array:
    """(NUM_ACTIONS, 2) array of (v, omega) for each discrete action."""
    v = jnp.repeat(jnp.asarray(SPEED_LEVELS), len(TURN_LEVELS)) * max_speed
    w = jnp.tile(jnp.asarray(TURN_LEVELS), len(SPEED_LEVELS)) * max_turn_rate
    return jnp.stack([v, w], -1)


def to_command(actions: jax.Array, max_speed: float, max_turn_rate: float) -> jax.Array:
    """int (N,) action indices or float (N, 2) (v, omega) -> clipped (N, 2) (v, omega).

    Reverse motion is not part of the model: v is clipped to [0, max_speed].
    """
    if jnp.issubdtype(actions.dtype, jnp.integer):
        return action_table(max_speed, max_turn_rate)[jnp.clip(actions, 0, NUM_ACTIONS - 1)]
    v = jnp.clip(actions[..., 0], 0.0, max_speed)
    w = jnp.clip(actions[..., 1], -max_turn_rate, max_turn_rate)
    return jnp.stack([v, w], -1)


def goal_frame_command(actions: jax.Array, pos: jax.Array, heading: jax.Array, goal: jax.Array, max_speed: float,
                       max_turn_rate: float, gain: float = 2.0) -> jax.Array:
    """int (N,) actions -> (N, 2) (v, omega) in the goal frame: the speed level as in
    `to_command`; the turn level picks a heading target offset from the bearing of the goal by
    TURN_LEVELS x 90 degrees (0 = at the goal; +-45, +-90 degrees to the left / right), tracked
    with omega = clip(gain x heading error). Action 12 is then full speed toward the goal, the
    scripted policy's command, and a table need not learn the bearing-to-turn map sector by sector."""
    a = jnp.clip(actions, 0, NUM_ACTIONS - 1)
    v = jnp.asarray(SPEED_LEVELS)[a // len(TURN_LEVELS)] * max_speed
    offset = jnp.asarray(TURN_LEVELS)[a % len(TURN_LEVELS)] * (jnp.pi / 2)
    to = goal - pos
    err = jnp.arctan2(to[:, 1], to[:, 0]) + offset - heading
    err = jnp.mod(err + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.stack([v, jnp.clip(gain * err, -max_turn_rate, max_turn_rate)], -1)


def chord_heading(heading: jax.Array, omega: jax.Array, dt: float) -> jax.Array:
    """Direction of the chord of a unicycle arc held for dt: the exact mean heading."""
    return heading + 0.5 * omega * dt


def chord_speed(v: jax.Array, omega: jax.Array, dt: float) -> jax.Array:
    """Chord length / dt of an arc: v * sinc(omega dt / 2), so a held (v, omega) lands exactly."""
    x = 0.5 * omega * dt
    return v * jnp.sinc(x / jnp.pi)


def wall_guard(pos: jax.Array, heading: jax.Array, cmd: jax.Array, dt: float, lo: float, hi: float) -> jax.Array:
    """Zero the forward speed of robots whose next chord would leave [lo, hi]^2 (they may still turn)."""
    v, w = cmd[:, 0], cmd[:, 1]
    th = chord_heading(heading, w, dt)
    nxt = pos + (chord_speed(v, w, dt) * dt)[:, None] * jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    inside = jnp.all((nxt >= lo) & (nxt <= hi), axis=-1)
    return jnp.stack([jnp.where(inside, v, 0.0), w], -1)


# ----------------------------------------------------------------------------- the pair axis
# Pairwise terms run over the slots of a neighbour structure (`neighbors.Candidates`); `pairs`
# None: all pairs of `pos`.


def _pairs(pos: jax.Array, pairs: Candidates | None) -> Candidates:
    return all_pairs(pos) if pairs is None else pairs


# ----------------------------------------------------------------------------- formation keeping


def formation_command(pos: jax.Array, heading: jax.Array, place: jax.Array, feedforward: jax.Array,
                      gain: float, projection_distance: float, max_speed: float, max_turn_rate: float,
                      labels: jax.Array | None = None, repulsion: float = 0.0, repulsion_range: float = 1.0,
                      robot_radius: float = 0.3, pairs: Candidates | None = None,
                      labels_j: jax.Array | None = None) -> jax.Array:
    """(N, 2) (v, omega) that drives each robot to its formation place (section 5.2).

    The desired velocity u = gain * (place - p) + feedforward (the community's mean velocity, so the
    term follows the community instead of holding it back) + repulsion from the members of the
    robot's own community closer than `repulsion_range` (surface gap): repulsion * (1 - gap /
    repulsion_range) along the unit vector away from each, so keeping formation never pushes two
    members into each other (`pairs`: the candidates to look in, None: all robots; `labels_j`: the
    community on each of their slots, if already gathered). u is mapped to the unicycle through a
    point `projection_distance` ahead of the robot: v = u . e, omega = (u . e_perp) / l, clipped to
    the limits (v >= 0: a place behind the robot makes it turn on the spot). Without repulsion, along this map
    d/dt |place - p|^2 / 2 = -v (u . e) <= 0 at a fixed place, so the distance never grows. It
    reads the robot's own state, its community's aggregate and (for repulsion) its neighbours.
    """
    e = jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    n = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], -1)
    u = gain * (place - pos) + feedforward
    if repulsion > 0 and labels is not None:
        pairs = _pairs(pos, pairs)
        dx, dy = pairs.dx, pairs.dy  # p_i - p_j
        dist = jnp.sqrt(dx * dx + dy * dy + 1e-12)
        same = pairs.valid & (labels[:, None] == (take(pairs, labels, -1) if labels_j is None else labels_j))
        push = jnp.where(same, jnp.clip(1.0 - (dist - 2 * robot_radius) / repulsion_range, 0.0, 1.0), 0.0)
        u = u + repulsion * jnp.stack([jnp.sum(push * dx / dist, 1), jnp.sum(push * dy / dist, 1)], -1)
    v = jnp.clip(jnp.sum(u * e, -1), 0.0, max_speed)
    w = jnp.clip(jnp.sum(u * n, -1) / projection_distance, -max_turn_rate, max_turn_rate)
    return jnp.stack([v, w], -1)


def blend(learned: jax.Array, formation: jax.Array, beta: float | jax.Array,
          keep: jax.Array | None = None) -> jax.Array:
    """(1 - beta) * learned + beta * formation: a convex mix, so it stays within the limits.
    `beta` may be a () array (a fused program's lane, `Variant.blend`): where it is 0 the
    learned command is selected, exactly what beta 0 gives (no arithmetic with weight 0);
    `keep` is then 1 - beta as a float beta rounds it (`Variant.keep`: float32(1 - 0.33) is not
    1 - float32(0.33))."""
    if isinstance(beta, (int, float)):
        return learned if beta == 0.0 else (1.0 - beta) * learned + beta * formation
    keep = 1.0 - beta if keep is None else keep
    return jnp.where(beta > 0, keep * learned + beta * formation, learned)


# ----------------------------------------------------------------------------- safety filter


def _speed_bounds(heading, w, dt, delta, pair_budget, normals, obstacle_budget):
    """Per robot, the largest forward speed each pair (N, K) and each surface (N, M) constraint
    allows for turn rate w (inf where a constraint does not bind at any speed); `delta` is
    p_i - p_j as (x, y) arrays."""
    th = chord_heading(heading, w, dt)
    e = jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    a = 2.0 * dt * (delta[0] * e[:, 0, None] + delta[1] * e[:, 1, None])  # d(2 delta . d_i) / dv_i
    ub_pair = jnp.where(a < 0, pair_budget / jnp.maximum(-a, 1e-12), jnp.inf)
    ao = dt * jnp.sum(normals * e[:, None, :], -1)
    ub_obs = jnp.where(ao < 0, obstacle_budget / jnp.maximum(-ao, 1e-12), jnp.inf)
    return ub_pair, ub_obs


def filter_reach(*, dt: float, robot_radius: float, margin: float, barrier_rate: float, yield_share: float,
                 max_speed: float, sensing_range: float) -> float:
    """Metres beyond which no robot pair can bind the filter: with k = barrier_rate, a pair's
    bound on v_i is k sigma (d^2 - D^2) / |2 dt delta . e_i| >= k sigma (d^2 - D^2) / (2 dt d), which
    is at least max_speed (no command asks for more) once k sigma d^2 - 2 dt max_speed d - k sigma
    D^2 >= 0, sigma >= yield_share. So pairs farther apart change no command, no hold and no wait:
    a neighbour structure need only hold pairs within this (or the sensing range, if shorter)."""
    k, d = barrier_rate * yield_share, 2 * robot_radius + margin
    v = dt * max_speed
    reach = (v + (v * v + k * k * d * d) ** 0.5) / k
    return min(sensing_range, reach * (1 + 1e-3) + 1e-3)  # a margin for rounding at the boundary


class Filtered(NamedTuple):
    """What `safety_filter` returns, per robot."""

    cmd: jax.Array  # (N, 2) the filtered (v, omega)
    started: jax.Array  # (N,) bool: began a keep-right manoeuvre
    waiting: jax.Array  # (N,) bool: waits for a robot with priority


def safety_filter(cmd: jax.Array, pos: jax.Array, heading: jax.Array, shares: jax.Array,
                  surface_normals: jax.Array, surface_gaps: jax.Array, yielding: jax.Array | None = None,
                  waited: jax.Array | None = None, *, dt: float, robot_radius: float, margin: float,
                  barrier_rate: float, sensing_range: float, yield_turn: float, max_speed: float,
                  max_turn_rate: float, max_wait: int = 0, pairs: Candidates | None = None) -> Filtered:
    """Closed-form discrete-time barrier filter for unicycles (section 5.3); one world.

    Barriers: h_ij = |p_i - p_j|^2 - D^2 with D = 2 r + margin for robot pairs within
    `sensing_range`, and g_ik = (distance from p_i to surface k) - r - margin for every obstacle
    and wall (all convex, so that distance is a convex function of p). A robot's displacement over
    the step is d_i = v_i sinc(omega_i dt / 2) dt e_i along its chord direction e_i, so
    h_ij' >= h_ij + 2 delta_ij . (d_i - d_j) and g_ik' >= g_ik + n_ik . d_i exactly. Robot i takes
    the share sigma_ij (`shares`, sigma_ij + sigma_ji <= 2 (1 - yield_share)) of each pair's budget;
    with k = barrier_rate,
        2 delta_ij . d_i >= -k sigma_ij h_ij,      n_ik . d_i >= -k g_ik,
    which gives h' >= (1 - 2 k max sigma) h >= 0 and g' >= (1 - k) g >= 0: from a safe
    state the world stays safe for any commands the robots' policies pick. Every constraint is
    linear in v_i, and with omega_i held each is a bound v_i <= b; the minimal change of the
    command is v_i = clip(min(v_ref, bounds), 0, max_speed), the exact solution of the one-variable
    QP. Whatever the manoeuvre below picks, its speed is bounded the same way, so the guarantee
    covers it.

    Liveness (braking alone deadlocks: two robots nose to nose both stop):
      * priority: the shares come from the priority rule (`pair_shares`); a robot held back by a
        pair in which it yields (its share < 1/2) WAITS: it keeps its turn rate and takes the
        bounded speed, so the priority robot passes first; for at most `max_wait` steps in a row
        (`waited` counts them, kept by the caller: a bounded hold);
      * keep right: a robot held back by a pair of equals, by a pair in which it has priority, by
        an obstacle or a wall, or waiting for longer than `max_wait`, turns right at
        `yield_turn` x max_turn_rate and asks for at least `yield_turn` x max_speed, so that two
        robots circle past each other; so does a robot still in such a manoeuvre (`yielding`,
        kept by the caller).
    A robot with v_ref = 0 (parked) is never held back, so it stays put. `pairs`: the neighbour
    lists the pair constraints come from (None: all robots), with `shares` (N, K) on the same
    slots.
    """
    n = pos.shape[0]
    pairs = _pairs(pos, pairs)
    dx, dy, real = pairs.dx, pairs.dy, pairs.valid  # p_i - p_j
    delta = (dx, dy)
    d2 = dx * dx + dy * dy
    near = (d2 < sensing_range ** 2) & real
    # k sigma h for pairs in range (inf elsewhere), k g for surfaces: what each may spend
    pair_budget = jnp.where(near, barrier_rate * shares * (d2 - (2 * robot_radius + margin) ** 2), jnp.inf)
    obstacle_budget = barrier_rate * (surface_gaps - margin)
    bounds = lambda w: _speed_bounds(heading, w, dt, delta, pair_budget, surface_normals, obstacle_budget)
    v_ref, w = cmd[:, 0], cmd[:, 1]
    ub_pair, ub_obs = bounds(w)
    pair_min, binding = argmin_last(ub_pair)
    obs_min = jnp.min(ub_obs, -1, initial=jnp.inf)
    held = jnp.minimum(pair_min, obs_min) < v_ref - 1e-6
    yields_there = jnp.take_along_axis(shares, binding[:, None], 1)[:, 0] < 0.5 - 1e-6
    waited = jnp.zeros((n,), jnp.int32) if waited is None else waited
    wait = held & (pair_min <= obs_min) & yields_there & (waited < max_wait)
    turn = held & ~wait & (yield_turn > 0)
    hold = turn if yielding is None else turn | (yielding & ~wait)
    w = jnp.where(hold, -yield_turn * max_turn_rate, w)
    v_ref = jnp.where(hold, jnp.maximum(v_ref, yield_turn * max_speed), v_ref)
    ub_pair, ub_obs = bounds(w)
    bound = jnp.minimum(jnp.min(ub_pair, -1, initial=jnp.inf), jnp.min(ub_obs, -1, initial=jnp.inf))
    v = jnp.clip(jnp.minimum(v_ref, bound), 0.0, max_speed)
    return Filtered(jnp.stack([v, jnp.clip(w, -max_turn_rate, max_turn_rate)], -1), turn, wait)


def avoid_steering(cmd: jax.Array, pos: jax.Array, heading: jax.Array, robot_radius: float, steer_range: float,
                   gain: float, max_turn_rate: float, ignore: jax.Array | None = None,
                   pairs: Candidates | None = None) -> jax.Array:
    """Turn each moving robot away from the robots ahead of it before the barrier filter has to
    brake: omega += gain * sum_j w_j * side_j, side_j = +1 (turn left) for a robot j ahead on the
    right and -1 for one on the left or dead ahead (keep right), w_j = (1 - gap_j / steer_range)
    * cos(bearing_j) for robots ahead within `steer_range` (surface gap); robots in `ignore`
    (N,) bool are not steered around; `pairs`: the neighbour lists to look in (None: all robots).
    Only omega changes: the filter's speed bound still applies."""
    pairs = _pairs(pos, pairs)
    dx, dy = -pairs.dx, -pairs.dy  # p_j - p_i
    c, s = jnp.cos(heading)[:, None], jnp.sin(heading)[:, None]
    fwd = c * dx + s * dy
    left = -s * dx + c * dy
    dist = jnp.sqrt(fwd ** 2 + left ** 2 + 1e-12)
    w = jnp.clip(1.0 - (dist - 2 * robot_radius) / steer_range, 0.0, 1.0) * jnp.clip(fwd / dist, 0.0, 1.0)
    w = jnp.where(pairs.valid, w, 0.0)
    if ignore is not None:
        w = jnp.where(take(pairs, ignore, True), 0.0, w)
    turn = gain * jnp.sum(w * jnp.where(left >= 0, -1.0, 1.0), -1)
    om = jnp.clip(cmd[:, 1] + turn, -max_turn_rate, max_turn_rate)
    return jnp.stack([cmd[:, 0], jnp.where(cmd[:, 0] > 0, om, cmd[:, 1])], -1)


def pair_shares(labels: jax.Array, own_priority: jax.Array, rx_priority: jax.Array, rx_valid: jax.Array,
                yield_share: float, pairs: Candidates | None = None, labels_j: jax.Array | None = None) -> jax.Array:
    """sigma_ij (N, N), or (N, K) on the slots of `pairs`: robot i's share of the pair (i, j)'s
    barrier budget (the priority rule).

    Robots of one community, or of communities that have not heard of each other, split evenly.
    Otherwise the community with the lower priority (as known to it: its own value against the
    latest one received over a bridge; ties go to the lower index) yields and takes `yield_share`.
    """
    pairs = all_pairs_of(labels.shape[0]) if pairs is None else pairs
    ci, cj = labels[:, None], jnp.maximum(take(pairs, labels, -1) if labels_j is None else labels_j, 0)
    s = rx_valid.shape[0]
    c, d = jnp.arange(s)[:, None], jnp.arange(s)[None, :]
    known = rx_valid & (c != d)  # (S, S): community c has heard of d
    yields = known & ((own_priority[:, None] < rx_priority) | ((own_priority[:, None] == rx_priority) & (c > d)))
    if s <= 31:  # each robot's row as the bits of one word: pure elementwise work on the pair axis,
        # no (N, K) gather of (S, S) entries, whose index tuples are the dear part on the CPU
        # (docs/BENCHMARKS.md, "Speed notes behind the code")
        word = lambda m: jnp.sum(m.astype(jnp.int32) << jnp.arange(s, dtype=jnp.int32), axis=1)[labels][:, None]
        bit = lambda m: ((word(m) >> cj) & 1).astype(bool)
        known_ij, yields_ij = bit(known), bit(yields)
    else:
        known_ij, yields_ij = known[ci, cj], yields[ci, cj]
    return jnp.where(known_ij, jnp.where(yields_ij, yield_share, 1.0 - yield_share), 0.5)
