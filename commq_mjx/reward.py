"""Formula 2: r_i = r_ind + lambda * r_com, every term kept apart so it can be logged as reward/<term>."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx.config import CommunityConfig

IND_TERMS = ("progress", "arrival", "collision", "obstacle", "time")
COM_TERMS = ("formation", "cohesion", "conflict")
FORMATION_DEV_CAP = 10.0  # metres; a robot far from its place is penalised no more than this


def community_reward(
    cfg: CommunityConfig,
    lam: float,
    *,
    prev_goal_dist: jax.Array,
    goal_dist: jax.Array,
    active: jax.Array,
    arrived_now: jax.Array,
    collided: jax.Array,
    touching: jax.Array,
    formation_dev: jax.Array,
    centroid_dist: jax.Array,
    in_conflict: jax.Array,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Per-robot reward (N,) and its terms (each (N,)); robots already parked get 0.

    Args:
      lam: the weight of r_com in this run (0 where the community reward is off).
      active: robots that had not arrived before this step.
      arrived_now: robots that reached their goal in this step.
      collided / touching / in_conflict: bool (N,) events of this step.
      formation_dev: ||(p_i - p̄_c) - d_i*|| in metres; centroid_dist: ||p_i - p̄_c||.
    """
    f = lambda b: b.astype(jnp.float32)
    ind = {
        "progress": cfg.w_progress * (prev_goal_dist - goal_dist),
        "arrival": cfg.arrival_bonus * f(arrived_now),
        "collision": -cfg.collision_penalty * f(collided),
        "obstacle": -cfg.obstacle_penalty * f(touching),
        "time": -cfg.time_cost * jnp.ones_like(goal_dist),
    }
    com = {
        "formation": -cfg.w_formation * jnp.minimum(formation_dev, FORMATION_DEV_CAP),
        "cohesion": -cfg.w_cohesion * jnp.maximum(centroid_dist - cfg.cohesion_radius, 0.0),
        "conflict": -cfg.conflict_penalty * f(in_conflict),
    }
    mask = f(active)
    terms = {k: v * mask for k, v in {**ind, **com}.items()}
    r_ind = sum(terms[k] for k in IND_TERMS)
    r_com = sum(terms[k] for k in COM_TERMS)
    total = r_ind + lam * r_com
    return total, {**terms, "individual": r_ind, "community": r_com, "total": total}
