"""Metrics, each defined once: per-step quantities inside the jitted step, per-episode summaries
for evaluation. Formulas are in docs/METRICS.md."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx.network import segment_mean


def formation_error(pos: jax.Array, labels: jax.Array, offsets: jax.Array, num_labels: int) -> jax.Array:
    """Mean over non-empty communities of the RMS over members of ||(p_i - p̄_c) - d_i*||.

    Invariant to translating a whole community; 0 when every member sits at its place.
    """
    centroid, counts = segment_mean(pos, labels, num_labels)
    dev = jnp.sum(((pos - centroid[labels]) - offsets) ** 2, axis=-1)
    ms, _ = segment_mean(dev, labels, num_labels)
    present = counts > 0
    return jnp.sum(jnp.where(present, jnp.sqrt(ms), 0.0)) / jnp.maximum(jnp.sum(present), 1.0)


def collision_matrix(dist: jax.Array, robot_radius: float) -> jax.Array:
    """Robot pairs (N, N) closer than two radii (their discs overlap)."""
    n = dist.shape[0]
    return (dist < 2 * robot_radius) & ~jnp.eye(n, dtype=bool)


def conflict_matrix(dist: jax.Array, labels: jax.Array, safety_distance: float) -> jax.Array:
    """Pairs (N, N) of robots of different communities within the safety distance."""
    return (dist < safety_distance) & (labels[:, None] != labels[None, :])


def min_separation(dist: jax.Array) -> jax.Array:
    n = dist.shape[0]
    return jnp.min(jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist))


def adjusted_rand_index(a, b) -> float:
    """Adjusted Rand index of two labelings (host-side numpy; 1 = same partition, ~0 = chance)."""
    import numpy as np
    from scipy.special import comb

    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(table, (ai, bi), 1)
    sum_ij = comb(table, 2).sum()
    sum_a = comb(table.sum(1), 2).sum()
    sum_b = comb(table.sum(0), 2).sum()
    expected = sum_a * sum_b / comb(len(a), 2)
    top = 0.5 * (sum_a + sum_b) - expected
    return float((sum_ij - expected) / top) if top > 0 else 1.0


# ----------------------------------------------------------------------------- episode summaries
# Host-side (numpy) summaries of greedy evaluation episodes; the formulas are in docs/METRICS.md.


def community_success(arrived, labels, num_communities):
    """(E, K) bool: every robot of community k reached its goal in episode e."""
    import numpy as np

    arrived = np.asarray(arrived, bool)
    return np.stack([arrived[:, labels == k].all(axis=1) for k in range(num_communities)], 1)


def completion_times(arrival_step, labels, num_communities, dt):
    """(E, K) seconds until the last robot of each community arrived (NaN where one never did)."""
    import numpy as np

    a = np.asarray(arrival_step, float)
    a[a < 0] = np.nan
    return np.stack([a[:, labels == k].max(axis=1) for k in range(num_communities)], 1) * dt


def path_efficiency(start, goal, path_length, arrived, goal_radius):
    """Per arrived robot: straight-line distance to the goal disc over the path driven, in (0, 1]."""
    import numpy as np

    straight = np.maximum(np.linalg.norm(np.asarray(goal) - np.asarray(start), axis=-1) - goal_radius, 0.0)
    ok = np.asarray(arrived, bool) & (np.asarray(path_length) > 1e-6)
    return np.where(ok, straight / np.maximum(np.asarray(path_length), 1e-6), np.nan)


def convergence(values, steps, plateau_frac: float = 0.2, level: float = 0.9) -> dict:
    """Convergence of a learning curve (greedy evaluations `values` at training `steps`).

    plateau: the mean of the last `plateau_frac` of the evaluations (at least one);
    steps_to_convergence: the first step at which the curve has covered `level` (90 %) of the way
      from its first value to that plateau (None when it never rises, or falls, toward it);
    auc: the curve's time-average, the trapezoid area over the training steps divided by their span;
    spread_last: max - min of the evaluations in the last `plateau_frac` of the training steps (at
      least two evaluations): a learner that solves and then forgets has a large spread.
    """
    import numpy as np

    v = np.asarray([np.nan if x is None else x for x in values], float)
    s = np.asarray(steps, float)
    ok = np.isfinite(v)
    v, s = v[ok], s[ok]
    if len(v) < 2:
        return {"plateau": float(v[-1]) if len(v) else None, "steps_to_convergence": None, "auc": None,
                "spread_last": None}
    late = s >= s[-1] - plateau_frac * (s[-1] - s[0]) - 1e-9
    late[-2:] = True
    spread = float(v[late].max() - v[late].min())
    tail = max(1, int(round(plateau_frac * len(v))))
    plateau = float(v[-tail:].mean())
    rise = plateau - v[0]
    if abs(rise) < 1e-9:
        first = None
    else:
        reached = (v - v[0]) / rise >= level
        first = int(s[np.argmax(reached)]) if reached.any() else None
    auc = float(np.trapezoid(v, s) / (s[-1] - s[0]))
    return {"plateau": plateau, "steps_to_convergence": first, "auc": auc, "spread_last": spread}
