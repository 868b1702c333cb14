"""Formula 2: r_i = r_ind + lambda * r_com, every term kept apart so it can be logged as reward/<term>.

r_ind (what every learner optimises): progress toward the goal, the arrival bonus, a penalty per
collision onset and a smaller one per step of overlap, a graded near-miss penalty for any
neighbour, obstacle and wall contact, a time cost, and (filter on) a penalty on the speed the
safety filter took away. r_com (the community reward): formation as potential-based shaping
gamma Phi(s') - Phi(s) with Phi = -w_formation * deviation from the formation place (or, as an
option, a per-step penalty), cohesion, and a penalty per conflict onset with another community.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx.config import CommunityConfig

IND_TERMS = ("progress", "arrival", "collision", "overlap", "near_miss", "obstacle", "time", "filter")
COM_TERMS = ("formation", "cohesion", "conflict")
TOTALS = ("individual", "community", "total")  # r_ind, r_com, r_ind + lambda r_com
TERMS = IND_TERMS + COM_TERMS + TOTALS  # the keys of `community_reward`'s terms (logged as reward/<key>)
FORMATION_DEV_CAP = 10.0  # metres; a robot far from its place counts no more than this


def formation_potential(cfg: CommunityConfig, formation_dev: jax.Array) -> jax.Array:
    """Phi(s) (N,) = -w_formation * min(deviation, cap): highest (0) at the formation place."""
    return -cfg.w_formation * jnp.minimum(formation_dev, FORMATION_DEV_CAP)


def community_reward(
    cfg: CommunityConfig,
    lam: float,
    *,
    discount: float,
    prev_goal_dist: jax.Array,
    goal_dist: jax.Array,
    active: jax.Array,
    arrived_now: jax.Array,
    collision_onset: jax.Array,
    overlapping: jax.Array,
    near_gap: jax.Array,
    touching: jax.Array,
    filter_cut: jax.Array,
    prev_potential: jax.Array,
    potential: jax.Array,
    centroid_dist: jax.Array,
    conflict_onset: jax.Array,
    in_conflict: jax.Array,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Per-robot reward (N,) and its terms (`TERMS`, each (N,)); robots already parked get 0.

    Args:
      lam: the weight of r_com in this run (0 where the community reward is off).
      discount: gamma of the learner, for the potential-based formation shaping.
      active: robots that had not arrived before this step.
      arrived_now: robots that reached their goal in this step (their next potential is 0:
        the episode ends for them, so shaping leaves the optimal policy unchanged).
      collision_onset / overlapping / touching / conflict_onset / in_conflict: bool (N,) events.
      near_gap: surface gap to the nearest robot (N,); filter_cut: speed the filter removed, as a
        fraction of max_speed (N,); prev_potential / potential: Phi before and after the step.
      centroid_dist: ||p_i - p̄_c||.
    """
    f = lambda b: b.astype(jnp.float32)
    near = jnp.clip(1.0 - near_gap / cfg.near_miss_gap, 0.0, 1.0)
    ind = {
        "progress": cfg.w_progress * (prev_goal_dist - goal_dist),
        "arrival": cfg.arrival_bonus * f(arrived_now),
        "collision": -cfg.collision_penalty * f(collision_onset),
        "overlap": -cfg.overlap_penalty * f(overlapping),
        "near_miss": -cfg.near_miss_penalty * near,
        "obstacle": -cfg.obstacle_penalty * f(touching),
        "time": -cfg.time_cost * jnp.ones_like(goal_dist),
        "filter": -cfg.filter_penalty * filter_cut,
    }
    if cfg.formation_reward == "shaping":
        formation = discount * jnp.where(arrived_now, 0.0, potential) - prev_potential
    else:
        formation = potential
    com = {
        "formation": formation,
        "cohesion": -cfg.w_cohesion * jnp.maximum(centroid_dist - cfg.cohesion_radius, 0.0),
        "conflict": -cfg.conflict_penalty * f(conflict_onset) - cfg.conflict_step_penalty * f(in_conflict),
    }
    mask = f(active)
    terms = {k: v * mask for k, v in {**ind, **com}.items()}
    r_ind = sum(terms[k] for k in IND_TERMS)
    r_com = sum(terms[k] for k in COM_TERMS)
    total = r_ind + lam * r_com
    return total, {**terms, **dict(zip(TOTALS, (r_ind, r_com, total)))}
