"""Stage 3, sensing: the communication graph and communities -> the exchange of community
aggregates -> each robot's percepts, its observation (Formula 1) and its tabular state."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx import communication, features, geometry
from commq_mjx.neighbors import Candidates, nearest, take
from commq_mjx.stages.state import Communities, Kinematics, Nearest, Sensed, Surfaces, World
from commq_mjx.stages.world_spec import WorldSpec


# ----------------------------------------------------------------------------- graph and communities
def communities(spec: WorldSpec, w: World, kin: Kinematics, key: jax.Array, cold: bool) -> Communities:
    """The graph on the communication-range candidates at the new positions, the communities
    (the task's, or detected on it every `detect_every` steps) and their aggregates."""
    cfg, s = spec.scenario, spec.num_labels
    k_drop, k_detect = jax.random.split(key)
    assigned = spec.assigned
    pairs = spec.neighbourhood.far(kin.pos, ((w.task_labels, -1),) if assigned else ())  # known labels: one gather
    adj = communication.comm_graph(pairs, cfg.comm_range, k_drop, spec.community.link_drop_prob)
    labels = w.task_labels if assigned else _detected(spec, w, adj, pairs, k_detect, cold)
    centroid, counts = communication.segment_mean(kin.pos, labels, s)
    mean_vel, _ = communication.segment_mean(kin.vel, labels, s)
    mean_gd, _ = communication.segment_mean(kin.goal_dist, labels, s)
    spread = jnp.linalg.norm(kin.pos - centroid[labels], axis=-1)
    radius = jnp.where(counts > 0, jax.ops.segment_max(spread, labels, s), 0.0)
    rank = w.rank if assigned else features.rank_in_community(labels)
    offsets = features.desired_offsets(labels, rank, _community_heading(spec, labels, kin, w.goal),
                                       cfg.formation_shape, cfg.formation_spacing, s)
    nbr_labels = pairs.extra[0] if assigned else take(pairs, labels, -1)
    return Communities(pairs=pairs, adj=adj, nbr_labels=nbr_labels, labels=labels, counts=counts, centroid=centroid,
                       mean_vel=mean_vel, mean_goal_dist=mean_gd, radius=radius, spread=spread, offsets=offsets)


def _detected(spec: WorldSpec, w: World, adj: jax.Array, pairs: Candidates, key: jax.Array, cold: bool) -> jax.Array:
    """Detected labels: from singletons at reset (three times the sweeps), else warm-started
    from the last labels every `detect_every` steps."""
    sweeps = spec.community.detect_iters * (3 if cold else 1)
    detect = lambda prev: communication.detect_communities(adj, prev, key, sweeps, pairs=pairs)
    if cold:
        return detect(jnp.arange(spec.num_robots, dtype=jnp.int32))
    due = jnp.mod(w.step, spec.community.detect_every) == 0
    return jax.lax.cond(due, lambda: detect(w.labels), lambda: w.labels)


def _community_heading(spec: WorldSpec, labels: jax.Array, kin: Kinematics, goal: jax.Array) -> jax.Array:
    """(S,) direction each community travels: the task's, or its members' mean goal direction."""
    if spec.assigned:
        return spec.places.travel_heading
    to_goal = goal - kin.pos
    unit = to_goal / jnp.maximum(jnp.linalg.norm(to_goal, axis=-1, keepdims=True), 1e-6)
    mean, _ = communication.segment_mean(unit, labels, spec.num_labels)
    return jnp.arctan2(mean[:, 1], mean[:, 0])


# ----------------------------------------------------------------------------- exchange
def exchange(spec: WorldSpec, w: World, c: Communities, now: jax.Array,
             enabled: jax.Array | None = None) -> communication.Exchange:
    """Communities joined by a bridge swap aggregates on exchange steps (`communication.exchange`).
    `enabled`: the world's switch (`Variant.exchange`; default the spec's), read where the spec's
    is on (a fused program's: on where any arm's is)."""
    links = communication.community_links(c.adj, c.labels, spec.num_labels, nbr_labels=c.nbr_labels)
    on = spec.control.exchange if enabled is None or not spec.control.exchange else enabled
    return communication.exchange(w.exchange, links, c.centroid, c.mean_vel, c.radius, -c.mean_goal_dist, c.counts, now,
                                  on)


# ----------------------------------------------------------------------------- percepts and features
def percepts(spec: WorldSpec, kin: Kinematics, goal: jax.Array, c: Communities, rx: communication.Exchange,
             held: jax.Array, near: Candidates, community: jax.Array) -> Sensed:
    """Each robot's percepts, its observation (Formula 1; `community` () bool: x̄_c(i) seen, else
    zeros in its place) and its tabular state index; also the surface gaps and each robot's
    distance to its nearest robot."""
    cfg, s = spec.scenario, spec.num_labels
    own = c.labels
    rc, rv = rx.centroid[own], rx.vel[own]  # (N, S, 2): what my community knows of each other one
    valid = rx.valid[own] & (jnp.arange(s)[None, :] != own[:, None])
    dc = jnp.where(valid, jnp.linalg.norm(rc - kin.pos[:, None], axis=-1), jnp.inf)
    j = jnp.argmin(dc, axis=-1)
    pick = lambda a: jnp.take_along_axis(a, j.reshape((-1, 1) + (1,) * (a.ndim - 2)), 1)[:, 0]
    other_known = jnp.any(valid, axis=-1)

    vecs, dists = geometry.surfaces(kin.pos, cfg.obstacle_set, cfg.arena, jnp)
    closest = jnp.argmin(dists, axis=-1)
    obst_vec = jnp.take_along_axis(vecs, closest[:, None, None], 1)[:, 0]
    nr = nearest_robot(kin, c, near)
    closing = -jnp.sum(nr.vec * (nr.vel - kin.vel), -1) / jnp.maximum(jnp.linalg.norm(nr.vec, axis=-1), 1e-6)
    ego = lambda v: features.rotate(v, -kin.heading)
    place = c.centroid[own] + c.offsets
    p = features.Percepts(
        goal_ego=ego(goal - kin.pos),
        speed=jnp.linalg.norm(kin.vel, axis=-1),
        turn_rate=kin.omega,
        obstacle_ego=ego(obst_vec),
        obstacle_gap=jnp.min(dists, -1) - cfg.robot_radius,
        robot_ego=ego(nr.vec),
        robot_gap=nr.dist - 2 * cfg.robot_radius,
        robot_closing=closing,
        robot_same=nr.same,
        held=held,
        centroid_ego=ego(c.centroid[own] - kin.pos),
        community_vel_ego=ego(c.mean_vel[own]),
        community_progress=c.mean_goal_dist[own] - kin.goal_dist,
        place_ego=ego(place - kin.pos),
        other_known=other_known,
        other_ego=jnp.where(other_known[:, None], ego(pick(rc) - kin.pos), 0.0),
        other_radius=jnp.where(other_known, pick(rx.radius[own]), 0.0),
        other_vel_ego=jnp.where(other_known[:, None], ego(pick(rv) - kin.vel), 0.0),
    )
    obs = features.observation(p, cfg.arena, cfg.max_speed, cfg.max_turn_rate, community)
    state_index = features.discretize(p, spec.discretizer, community, spec.control.safety_filter)
    # surface gaps: walls first (geometry.NUM_WALLS), then obstacles
    wall_gap = jnp.min(dists[:, :geometry.NUM_WALLS], -1) - cfg.robot_radius
    obstacle_gap = (jnp.min(dists[:, geometry.NUM_WALLS:], -1) - cfg.robot_radius
                    if dists.shape[1] > geometry.NUM_WALLS else jnp.full_like(wall_gap, jnp.inf))
    return Sensed(obs=obs, state_index=state_index, place=place, wall_gap=wall_gap, obstacle_gap=obstacle_gap,
                  robot_gap=p.robot_gap, nearest_dist=nr.dist,
                  surfaces=filter_surfaces(spec, vecs, dists) if spec.control.safety_filter else None)


def filter_surfaces(spec: WorldSpec, vecs: jax.Array, dists: jax.Array) -> Surfaces:
    """`geometry.surfaces`' vectors and distances as the safety filter reads them."""
    normal = -vecs / jnp.maximum(jnp.linalg.norm(vecs, axis=-1, keepdims=True), 1e-9)
    return Surfaces(normal=normal, gap=dists - spec.scenario.robot_radius)


def surfaces_at(spec: WorldSpec, pos: jax.Array) -> Surfaces:
    """`Surfaces` of positions (..., N, 2), any leading axes (one row of points at a time)."""
    cfg = spec.scenario
    flat = pos.reshape(-1, 2)
    s = filter_surfaces(spec, *geometry.surfaces(flat, cfg.obstacle_set, cfg.arena, jnp))
    return jax.tree.map(lambda x: x.reshape(pos.shape[:-1] + x.shape[1:]), s)


def nearest_robot(kin: Kinematics, c: Communities, near: Candidates) -> Nearest:
    """Per robot the vector to its nearest other robot, their distance, whether it is of the
    robot's community and its velocity: the nearer of the short-range and the
    communication-range candidates' nearest (one and the same over all pairs), so that on a grid
    a full far cell (a jam) cannot hide a close robot; a robot that sees none within either
    reach sees none (vector 0, distance inf)."""
    (dn, jn, vn), (df, jf, vf) = nearest(near), nearest(c.pairs)
    by_near = dn <= df
    dist = jnp.where(by_near, dn, df)
    found = jnp.isfinite(dist)
    j = jnp.where(found, jnp.where(by_near, jn, jf), 0)
    vec = jnp.where(found[:, None], jnp.where(by_near[:, None], vn, vf), 0.0)
    return Nearest(vec=vec, dist=dist, same=found & (c.labels[j] == c.labels),
                   vel=jnp.where(found[:, None], kin.vel[j], kin.vel))
