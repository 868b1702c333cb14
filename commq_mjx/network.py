"""Range-limited communication graph, community detection, modularity, bridges, message counts.

Everything here is pure JAX over one world (robots on the leading axis) and vmaps over worlds.
Community labels are integer ids in [0, num_labels); a community keeps the id it had, so
identities stay stable while detection is warm-started from the previous labels.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from commq_mjx.neighbors import Candidates, pair_uniform, slot_counts


def segment_mean(x: jax.Array, labels: jax.Array, num_labels: int) -> tuple[jax.Array, jax.Array]:
    """Mean of x (N, ...) per label (empty communities give 0) and the counts (S,)."""
    counts = jax.ops.segment_sum(jnp.ones_like(labels, jnp.float32), labels, num_labels)
    sums = jax.ops.segment_sum(x, labels, num_labels)
    shape = (num_labels,) + (1,) * (x.ndim - 1)
    return sums / jnp.maximum(counts, 1.0).reshape(shape), counts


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


def exchange(prev: Exchange, links: jax.Array, centroid: jax.Array, mean_vel: jax.Array, radius: jax.Array,
             priority: jax.Array, counts: jax.Array, now: jax.Array, enabled: bool) -> Exchange:
    """On exchange steps (`now`), communities joined by a bridge (`links`, the (S, S) bridged
    pairs) swap aggregates (S, ...); otherwise, and between communities without a bridge, each
    keeps what it last received."""
    links = links & now & enabled
    alive = (counts[:, None] > 0) & (counts[None, :] > 0)
    s = links.shape[0]

    def take(new, old):
        new = jnp.broadcast_to(new[None], (s,) + new.shape)
        return jnp.where(links.reshape(links.shape + (1,) * (new.ndim - 2)), new, old)

    return Exchange(centroid=take(centroid, prev.centroid), vel=take(mean_vel, prev.vel),
                    radius=take(radius, prev.radius), priority=take(priority, prev.priority),
                    valid=(prev.valid | links) & alive)


# ----------------------------------------------------------------------------- neighbour lists
# The same quantities on a graph given per robot as (N, M) slots (`neighbors.Candidates`): `nbr`
# the other robot (N at padding), `adj` whether that slot is a link, `nbr_labels` the other
# robot's community. Counts are sums of 0/1 floats, exact in float32, so each equals its
# all-pairs form above bit for bit when the lists hold every link.


def comm_graph_list(pairs: Candidates, comm_range: float, key: jax.Array | None = None,
                    drop_prob: float = 0.0) -> jax.Array:
    """(N, M) bool links on the slots of `pairs`: those within range; each link drops with
    `drop_prob` (one draw per unordered pair, so the graph stays symmetric)."""
    adj = pairs.valid & (pairs.dist < comm_range)
    if drop_prob > 0.0:
        n = adj.shape[0]
        adj = adj & (pair_uniform(key, jnp.arange(n)[:, None], pairs.idx, n) >= drop_prob)
    return adj


def link_counts(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per robot its links and those inside its community, (N,) float32 each: one packed
    reduction over the slots (`neighbors.slot_counts`)."""
    c = slot_counts(adj, adj & (nbr_labels == labels[:, None])).astype(jnp.float32)
    return c[:, 0], c[:, 1]


def modularity_list(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array, num_labels: int,
                    resolution: float = 1.0) -> jax.Array:
    """`modularity` of the graph held in neighbour lists."""
    deg, inside = link_counts(adj, labels, nbr_labels)
    two_m = jnp.sum(deg)
    e = jax.ops.segment_sum(inside, labels, num_labels)
    d = jax.ops.segment_sum(deg, labels, num_labels)
    safe = jnp.maximum(two_m, 1e-12)
    q = jnp.sum(e / safe - resolution * (d / safe) ** 2)
    return jnp.where(two_m > 0, q, 0.0)


def bridges_list(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`bridges` on neighbour lists: bridge slots (N, M) and bridge robots (N,)."""
    deg, inside = link_counts(adj, labels, nbr_labels)
    return adj & (nbr_labels != labels[:, None]), deg > inside


def community_links_list(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array, num_labels: int) -> jax.Array:
    """`community_links` on neighbour lists: (S, S) bool."""
    s = num_labels
    edges = adj & (nbr_labels != labels[:, None])
    if s <= 31:  # each robot's reachable communities as the bits of one word: one OR-reduction
        bit = jnp.where(edges, jnp.left_shift(1, jnp.maximum(nbr_labels, 0)), 0).astype(jnp.int32)
        reach = jax.lax.reduce(bit, jnp.int32(0), jax.lax.bitwise_or, (1,))
        reach = ((reach[:, None] >> jnp.arange(s)) & 1).astype(jnp.float32)  # (N, S)
        return ((onehot(labels, s).T @ reach) > 0) & ~jnp.eye(s, dtype=bool)
    rows = jnp.broadcast_to(labels[:, None], adj.shape)
    cols = jnp.where(edges, nbr_labels, s)  # non-bridges scatter out of range (dropped)
    return jnp.zeros((s, s), bool).at[rows, cols].set(True, mode="drop")


def message_counts_list(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array, num_labels: int,
                        exchange_now: jax.Array) -> dict:
    """`message_counts` on neighbour lists."""
    n = adj.shape[0]
    sizes = jnp.sum(onehot(labels, num_labels), axis=0)
    tree = jnp.sum(2.0 * jnp.maximum(sizes - 1.0, 0.0))
    deg, inside = link_counts(adj, labels, nbr_labels)
    bridge = jnp.where(exchange_now, jnp.sum(deg - inside), 0.0)
    return {
        "community": tree + bridge,
        "all_neighbours": jnp.sum(deg),
        "all_to_all": jnp.float32(n * (n - 1)),
    }


def _group_sum(k1: jax.Array, k2: jax.Array, v: jax.Array) -> jax.Array:
    """For each element e (E,), the sum of v over all elements with the same key (k1, k2): one
    sort, O(E log E) time and O(E) memory (no table over all key pairs)."""
    e = v.shape[0]
    s1, s2, vs, perm = jax.lax.sort((k1, k2, v, jnp.arange(e, dtype=jnp.int32)), num_keys=2)
    new = jnp.concatenate([jnp.ones((1,), bool), (s1[1:] != s1[:-1]) | (s2[1:] != s2[:-1])])
    seg = jnp.cumsum(new) - 1
    sums = jax.ops.segment_sum(vs, seg, e)[seg]
    return jnp.zeros_like(v).at[perm].set(sums)


def _local_moving_edges(src: jax.Array, dst: jax.Array, w: jax.Array, labels: jax.Array, key: jax.Array,
                        sweeps: int) -> jax.Array:
    """`_local_moving` on a weighted graph given as directed edges (E,) over nodes [0, n), both
    directions present, self-loops allowed (they count in a node's degree, not in its links).
    Same arithmetic and tie rule (the lowest community id among the best), so the same moves."""
    n = labels.shape[0]
    k = jax.ops.segment_sum(w, src, n)
    two_m = jnp.maximum(jnp.sum(w), 1e-12)
    off = jnp.where(src != dst, w, 0.0)
    link = off > 0

    def sweep(labels, key):
        c, own = labels[dst], labels[src]
        tot = jax.ops.segment_sum(k, labels, n)
        k_in = _group_sum(src, jnp.where(link, c, n), off)  # weight from src into community c
        k_src = k[src]
        score = jnp.where(link, k_in - k_src * (tot[c] - k_src * (c == own)) / two_m, -jnp.inf)
        k_in_own = jax.ops.segment_sum(jnp.where(c == own, off, 0.0), src, n)
        score_own = k_in_own - k * (tot[labels] - k) / two_m
        best = jnp.maximum(jax.ops.segment_max(score, src, n), score_own)
        best_c = jax.ops.segment_min(jnp.where(link & (score == best[src]), c, n), src, n)
        best_c = jnp.where((score_own == best) & (labels < best_c), labels, best_c).astype(labels.dtype)
        move = (best - score_own > 1e-6) & jax.random.bernoulli(key, 0.5, (n,))
        return jnp.where(move, best_c, labels), None

    labels, _ = jax.lax.scan(sweep, labels, jax.random.split(key, sweeps))
    return labels


def detect_communities_list(nbr: jax.Array, adj: jax.Array, prev_labels: jax.Array, key: jax.Array,
                            sweeps: int = 8) -> jax.Array:
    """`detect_communities` on neighbour lists (N, M): the same two Louvain levels and refinement,
    on the edge list (level 2's community graph is the robots' edges with both ends relabelled,
    self-loops included, as the dense h^T A h has them). O(N M log(N M)) per sweep."""
    n, m = nbr.shape
    src = jnp.repeat(jnp.arange(n, dtype=jnp.int32), m)
    dst = jnp.where(adj, nbr, 0).ravel()  # padding points at node 0 with weight 0
    w = adj.ravel().astype(jnp.float32)
    k1, k2, k3 = jax.random.split(key, 3)
    labels = _local_moving_edges(src, dst, w, prev_labels, k1, sweeps)
    merged = _local_moving_edges(labels[src], labels[dst], w, jnp.arange(n, dtype=labels.dtype), k2, sweeps)
    labels = merged[labels]
    return _local_moving_edges(src, dst, w, labels, k3, sweeps)
