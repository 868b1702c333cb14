"""Metrics, each defined once: per-step quantities inside the jitted step, per-episode summaries
for evaluation. Formulas are in docs/METRICS.md."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx.features import segment_mean


def formation_error(pos: jax.Array, labels: jax.Array, offsets: jax.Array, num_slots: int) -> jax.Array:
    """Mean over non-empty communities of the RMS over members of ||(p_i - p̄_c) - d_i*||.

    Invariant to translating a whole community; 0 when every member sits at its place.
    """
    centroid, counts = segment_mean(pos, labels, num_slots)
    dev = jnp.sum(((pos - centroid[labels]) - offsets) ** 2, axis=-1)
    ms, _ = segment_mean(dev, labels, num_slots)
    present = counts > 0
    return jnp.sum(jnp.where(present, jnp.sqrt(ms), 0.0)) / jnp.maximum(jnp.sum(present), 1.0)


def upper_pairs(mask: jax.Array) -> jax.Array:
    """Count of unordered pairs i < j where the symmetric (N, N) mask holds."""
    return jnp.sum(jnp.triu(mask, 1).astype(jnp.float32))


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
