"""Stage 4, events: robot pairs in contact and in conflict, the onsets against the last step's,
and what each robot went through (`Events`), as the reward and the metrics read them."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx import neighbors
from commq_mjx.stages.state import Communities, Events, PairEvents, Sensed, World
from commq_mjx.stages.world_spec import WorldSpec

CONTACT_TOL = 0.01  # metres: a gap below this counts as touching


def near_pairs(spec: WorldSpec, prev: World, pos: jax.Array, labels: jax.Array) -> neighbors.Candidates:
    """The short-range candidates at `pos`, with each slot's community and its robot's position
    and community at the last step (for the onsets), in one gather."""
    far = neighbors.FAR
    return spec.neighbourhood.near(pos, ((labels, -1), (prev.pos[:, 0], far), (prev.pos[:, 1], far),
                                         (prev.labels, -1)))


def pair_events(spec: WorldSpec, prev: World, labels: jax.Array, p: neighbors.Candidates, cold: bool) -> PairEvents:
    """Contacts and conflicts now on the slots of `p` (`near_pairs`), and their onsets against
    the last step's (none at reset). Where a slot is the same robot at every step (all pairs)
    the last step's masks are the world's; on a grid the last step's pairs on today's slots are
    recomputed from its positions and communities, so no (N, N) state is kept."""
    cfg = spec.scenario
    r2, safe = 2 * cfg.robot_radius, cfg.safety_distance
    lab_j, px_j, py_j, plab_j = p.extra
    same = lab_j == labels[:, None]
    collide = p.valid & (p.dist < r2)
    conflict = p.valid & (p.dist < safe) & ~same
    if cold:
        was_collide, was_conflict = collide, conflict
    elif p.everyone:
        was_collide, was_conflict = prev.collide, prev.conflict
    else:
        pdx, pdy = prev.pos[:, 0, None] - px_j, prev.pos[:, 1, None] - py_j
        pd = jnp.sqrt(pdx * pdx + pdy * pdy + 1e-12)
        was_collide = pd < r2
        was_conflict = (pd < safe) & (plab_j != prev.labels[:, None])
    return PairEvents(collide=collide, conflict=conflict, collide_onset=collide & ~was_collide,
                      conflict_onset=conflict & ~was_conflict, pairs=p, same=same).pair_counts()


def kept(pe: PairEvents) -> tuple[jax.Array, jax.Array]:
    """(collide, conflict) as the world keeps them for the next step's onsets (`pair_events`):
    the slot masks where a slot is the same robot at every step (all pairs), else per robot
    whether it is in any such pair."""
    if pe.pairs.everyone:
        return pe.collide, pe.conflict
    return pe.counts["collide"] > 0, pe.counts["conflict"] > 0


def robot_events(pe: PairEvents, sensed: Sensed, c: Communities) -> Events:
    """What happened to each robot at this step."""
    n_of = pe.counts
    return Events(overlapping=n_of["collide"] > 0, collision_onset=n_of["collide_onset"] > 0,
                  in_conflict=n_of["conflict"] > 0, conflict_onset=n_of["conflict_onset"] > 0,
                  touching_obstacle=sensed.obstacle_gap < CONTACT_TOL, touching_wall=sensed.wall_gap < CONTACT_TOL,
                  near_gap=sensed.robot_gap, centroid_dist=c.spread)
