"""Range-limited communication graph, community detection, modularity, bridges, message counts.

Everything here is pure JAX over one world (robots on the leading axis) and vmaps over worlds.
Community labels are integer ids in [0, num_labels); a community keeps the id it had, so
identities stay stable while detection is warm-started from the previous labels.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


def pairwise_distance(pos: jax.Array) -> jax.Array:
    """(N, 2) -> (N, N) Euclidean distances."""
    d = pos[:, None, :] - pos[None, :, :]
    return jnp.sqrt(jnp.sum(d * d, axis=-1) + 1e-12) * (1.0 - jnp.eye(pos.shape[0]))


def comm_graph(dist: jax.Array, comm_range: float, key: jax.Array | None = None,
               drop_prob: float = 0.0) -> jax.Array:
    """Symmetric boolean adjacency (N, N) of robots within range; each link drops with `drop_prob`."""
    n = dist.shape[0]
    adj = (dist < comm_range) & ~jnp.eye(n, dtype=bool)
    if drop_prob > 0.0:
        u = jnp.triu(jax.random.uniform(key, (n, n)), 1)
        adj = adj & ((u + u.T) >= drop_prob)
    return adj


def onehot(labels: jax.Array, num_labels: int) -> jax.Array:
    return jax.nn.one_hot(labels, num_labels, dtype=jnp.float32)


def modularity(adj: jax.Array, labels: jax.Array, num_labels: int, resolution: float = 1.0) -> jax.Array:
    """Newman modularity of a partition of a (weighted, symmetric) graph; 0 for an empty graph.

    Q = sum_c [ e_c / 2m - resolution * (d_c / 2m)^2 ], with e_c the summed weight of ordered
    pairs inside c and d_c the summed degree of c; equals `networkx.community.modularity`.
    """
    a = adj.astype(jnp.float32)
    h = onehot(labels, num_labels)
    two_m = jnp.sum(a)
    e = jnp.sum(h * (a @ h), axis=0)
    d = h.T @ jnp.sum(a, axis=1)
    safe = jnp.maximum(two_m, 1e-12)
    q = jnp.sum(e / safe - resolution * (d / safe) ** 2)
    return jnp.where(two_m > 0, q, 0.0)


def _local_moving(a: jax.Array, labels: jax.Array, key: jax.Array, sweeps: int) -> jax.Array:
    """Louvain's local-moving phase, synchronous: each sweep a random half of the nodes move to
    the neighbouring community of largest modularity gain (moving half avoids swap cycles)."""
    n = a.shape[0]
    off = a * (1.0 - jnp.eye(n))
    k = jnp.sum(a, axis=1)
    two_m = jnp.maximum(jnp.sum(a), 1e-12)

    def sweep(labels, key):
        h = onehot(labels, n)
        k_in = off @ h  # (n, n): weight from node i into community c
        tot = h.T @ k  # (n,): degree of community c
        tot_wo = tot[None, :] - k[:, None] * h  # community degree without node i
        score = k_in - k[:, None] * tot_wo / two_m
        candidate = (k_in > 0) | (h > 0)
        score = jnp.where(candidate, score, -jnp.inf)
        best = jnp.argmax(score, axis=1).astype(labels.dtype)
        gain = jnp.max(score, axis=1) - jnp.take_along_axis(score, labels[:, None], 1)[:, 0]
        move = (gain > 1e-6) & jax.random.bernoulli(key, 0.5, (n,))
        return jnp.where(move, best, labels), None

    labels, _ = jax.lax.scan(sweep, labels, jax.random.split(key, sweeps))
    return labels


def detect_communities(adj: jax.Array, prev_labels: jax.Array, key: jax.Array, sweeps: int = 8) -> jax.Array:
    """Modularity-greedy community detection (two Louvain levels), warm-started from `prev_labels`.

    Level 1 moves robots between communities; level 2 moves whole communities (merging them)
    on the graph of communities; a last level-1 pass refines. Labels stay in [0, N).
    """
    n = adj.shape[0]
    a = adj.astype(jnp.float32)
    k1, k2, k3 = jax.random.split(key, 3)
    labels = _local_moving(a, prev_labels, k1, sweeps)
    h = onehot(labels, n)
    agg = h.T @ a @ h  # (n, n) weights between communities, self-loops on the diagonal
    merged = _local_moving(agg, jnp.arange(n, dtype=labels.dtype), k2, sweeps)
    labels = merged[labels]
    return _local_moving(a, labels, k3, sweeps)


def bridges(adj: jax.Array, labels: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Bridge links (N, N) joining different communities, and bridge robots (N,) holding one."""
    edges = adj & (labels[:, None] != labels[None, :])
    return edges, jnp.any(edges, axis=1)


def community_links(adj: jax.Array, labels: jax.Array, num_labels: int) -> jax.Array:
    """(S, S) bool: communities c != d joined by at least one bridge link."""
    h = onehot(labels, num_labels)
    w = h.T @ adj.astype(jnp.float32) @ h
    return (w > 0) & ~jnp.eye(num_labels, dtype=bool)


def message_counts(adj: jax.Array, labels: jax.Array, num_labels: int, exchange_now: jax.Array) -> dict:
    """Messages sent in one step under three schemes.

    community: each community's aggregate is gathered and broadcast over a spanning tree
      (2 (n_c - 1) messages), plus, on exchange steps, one aggregate each way over every bridge.
    all_neighbours: every robot sends its state to every neighbour (2 E).
    all_to_all: every robot sends its state to every other robot (N (N - 1)).
    """
    n = adj.shape[0]
    sizes = jnp.sum(onehot(labels, num_labels), axis=0)
    tree = jnp.sum(2.0 * jnp.maximum(sizes - 1.0, 0.0))
    edges, _ = bridges(adj, labels)
    bridge = jnp.where(exchange_now, jnp.sum(edges.astype(jnp.float32)), 0.0)
    return {
        "community": tree + bridge,
        "all_neighbours": jnp.sum(adj.astype(jnp.float32)),
        "all_to_all": jnp.float32(n * (n - 1)),
    }


@struct.dataclass
class Exchange:
    """What each community has last heard of every other one over bridges: row c is community
    c's knowledge, (S, S, ...); `valid[c, d]` says c has heard of d at all."""

    centroid: jax.Array  # (S, S, 2)
    vel: jax.Array  # (S, S, 2)
    radius: jax.Array  # (S, S)
    priority: jax.Array  # (S, S)
    valid: jax.Array  # (S, S) bool

    @classmethod
    def empty(cls, num_labels: int) -> "Exchange":
        s = num_labels
        return cls(centroid=jnp.zeros((s, s, 2)), vel=jnp.zeros((s, s, 2)), radius=jnp.zeros((s, s)),
                   priority=jnp.zeros((s, s)), valid=jnp.zeros((s, s), bool))


def exchange(prev: Exchange, adj: jax.Array, labels: jax.Array, num_labels: int, centroid: jax.Array,
             mean_vel: jax.Array, radius: jax.Array, priority: jax.Array, counts: jax.Array,
             now: jax.Array, enabled: bool) -> Exchange:
    """On exchange steps (`now`), communities joined by a bridge swap aggregates (S, ...);
    otherwise, and between communities without a bridge, each keeps what it last received."""
    links = community_links(adj, labels, num_labels) & now & enabled
    alive = (counts[:, None] > 0) & (counts[None, :] > 0)
    s = num_labels

    def take(new, old):
        new = jnp.broadcast_to(new[None], (s,) + new.shape)
        return jnp.where(links.reshape(links.shape + (1,) * (new.ndim - 2)), new, old)

    return Exchange(centroid=take(centroid, prev.centroid), vel=take(mean_vel, prev.vel),
                    radius=take(radius, prev.radius), priority=take(priority, prev.priority),
                    valid=(prev.valid | links) & alive)
