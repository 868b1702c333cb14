"""Range-limited communication graph, community detection, modularity, bridges, message counts.

Everything here is pure JAX over one world (robots on the leading axis) and vmaps over worlds.
A graph is its links on the slots of a neighbour structure (`neighbors.Candidates`): `adj`
(N, K) bool, with `nbr_labels` (N, K) the community of each slot's robot. Every quantity is
written once against that; `pairs=None` means all pairs, where `adj` is the (N, N) matrix.
Counts are sums of 0/1 values, exact in float32, so a grid that holds every link gives the
all-pairs results bit for bit. Community labels are integer ids in [0, num_labels); a community
keeps the id it had, so identities stay stable while detection is warm-started from the
previous labels.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from commq_mjx.neighbors import Candidates, all_pairs_of, slot_counts, take


def segment_mean(x: jax.Array, labels: jax.Array, num_labels: int) -> tuple[jax.Array, jax.Array]:
    """Mean of x (N, ...) per label (empty communities give 0) and the counts (S,)."""
    counts = jax.ops.segment_sum(jnp.ones_like(labels, jnp.float32), labels, num_labels)
    sums = jax.ops.segment_sum(x, labels, num_labels)
    shape = (num_labels,) + (1,) * (x.ndim - 1)
    return sums / jnp.maximum(counts, 1.0).reshape(shape), counts


def onehot(labels: jax.Array, num_labels: int) -> jax.Array:
    return jax.nn.one_hot(labels, num_labels, dtype=jnp.float32)


def comm_graph(pairs: Candidates, comm_range: float, key: jax.Array | None = None,
               drop_prob: float = 0.0) -> jax.Array:
    """(N, K) bool links on the slots of `pairs`: those within range; each link drops with
    `drop_prob` (one draw per unordered pair, so the graph stays symmetric)."""
    adj = pairs.valid & (pairs.dist < comm_range)
    if drop_prob > 0.0:
        adj = adj & (pairs.pair_uniform(key) >= drop_prob)
    return adj


def _slot_labels(adj: jax.Array, labels: jax.Array, pairs: Candidates | None, nbr_labels: jax.Array | None):
    """The community of each slot's robot: as given, else gathered on `pairs` (None: all pairs)."""
    if nbr_labels is not None:
        return nbr_labels
    return take(all_pairs_of(adj.shape[0]) if pairs is None else pairs, labels, -1)


def link_counts(adj: jax.Array, labels: jax.Array, nbr_labels: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per robot its links and those inside its community, (N,) float32 each: one packed
    reduction over the slots (`neighbors.slot_counts`)."""
    c = slot_counts(adj, adj & (nbr_labels == labels[:, None])).astype(jnp.float32)
    return c[:, 0], c[:, 1]


def modularity(adj: jax.Array, labels: jax.Array, num_labels: int, resolution: float = 1.0, *,
               pairs: Candidates | None = None, nbr_labels: jax.Array | None = None) -> jax.Array:
    """Newman modularity of a partition of the graph; 0 for an empty graph.

    Q = sum_c [ e_c / 2m - resolution * (d_c / 2m)^2 ], with e_c the links (ordered pairs)
    inside c and d_c the summed degree of c; equals `networkx.community.modularity`.
    """
    deg, inside = link_counts(adj, labels, _slot_labels(adj, labels, pairs, nbr_labels))
    two_m = jnp.sum(deg)
    e = jax.ops.segment_sum(inside, labels, num_labels)
    d = jax.ops.segment_sum(deg, labels, num_labels)
    safe = jnp.maximum(two_m, 1e-12)
    q = jnp.sum(e / safe - resolution * (d / safe) ** 2)
    return jnp.where(two_m > 0, q, 0.0)


def bridges(adj: jax.Array, labels: jax.Array, *, pairs: Candidates | None = None,
            nbr_labels: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Bridge links (N, K) joining different communities, and bridge robots (N,) holding one."""
    nbr_labels = _slot_labels(adj, labels, pairs, nbr_labels)
    deg, inside = link_counts(adj, labels, nbr_labels)
    return adj & (nbr_labels != labels[:, None]), deg > inside


def community_links(adj: jax.Array, labels: jax.Array, num_labels: int, *, pairs: Candidates | None = None,
                    nbr_labels: jax.Array | None = None) -> jax.Array:
    """(S, S) bool: communities c != d joined by at least one bridge link."""
    s = num_labels
    nbr_labels = _slot_labels(adj, labels, pairs, nbr_labels)
    edges = adj & (nbr_labels != labels[:, None])
    if s <= 31:  # each robot's reachable communities as the bits of one word: one OR-reduction
        bit = jnp.where(edges, jnp.left_shift(1, jnp.maximum(nbr_labels, 0)), 0).astype(jnp.int32)
        reach = jax.lax.reduce(bit, jnp.int32(0), jax.lax.bitwise_or, (1,))
        reach = ((reach[:, None] >> jnp.arange(s)) & 1).astype(jnp.float32)  # (N, S)
        return ((onehot(labels, s).T @ reach) > 0) & ~jnp.eye(s, dtype=bool)
    rows = jnp.broadcast_to(labels[:, None], adj.shape)
    cols = jnp.where(edges, nbr_labels, s)  # non-bridges scatter out of range (dropped)
    return jnp.zeros((s, s), bool).at[rows, cols].set(True, mode="drop")


def message_counts(adj: jax.Array, labels: jax.Array, num_labels: int, exchange_now: jax.Array, *,
                   pairs: Candidates | None = None, nbr_labels: jax.Array | None = None) -> dict:
    """Messages sent in one step under three schemes.

    community: each community's aggregate is gathered and broadcast over a spanning tree
      (2 (n_c - 1) messages), plus, on exchange steps, one aggregate each way over every bridge.
    all_neighbours: every robot sends its state to every neighbour (2 E).
    all_to_all: every robot sends its state to every other robot (N (N - 1)).
    """
    n = adj.shape[0]
    sizes = jnp.sum(onehot(labels, num_labels), axis=0)
    tree = jnp.sum(2.0 * jnp.maximum(sizes - 1.0, 0.0))
    deg, inside = link_counts(adj, labels, _slot_labels(adj, labels, pairs, nbr_labels))
    bridge = jnp.where(exchange_now, jnp.sum(deg - inside), 0.0)
    return {
        "community": tree + bridge,
        "all_neighbours": jnp.sum(deg),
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
             priority: jax.Array, counts: jax.Array, now: jax.Array, enabled: bool | jax.Array) -> Exchange:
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


# ----------------------------------------------------------------------------- community detection
# Louvain's local moving is written once (`_local_moving`) over a weighted graph in one of two
# forms: its (n, n) matrix (all pairs: a few small matrix products, faster than the edge form on
# the CPU; how much: docs/BENCHMARKS.md "Speed notes behind the code") or its directed edges (the
# grid's slots: O(E log E) per sweep, no (N, N) array). Weights are integer link counts, so both
# forms make the same moves.


class _Matrix(NamedTuple):
    """A weighted graph as its (n, n) matrix, self-loops on the diagonal."""

    w: jax.Array

    def degree(self) -> jax.Array:
        return jnp.sum(self.w, axis=1)

    def into(self, labels: jax.Array):
        """Each candidate (node i, community c), here every pair as (n, n): c, the weight from i
        into c (self-loops apart), whether c is a candidate (linked, or i's own), and the weight
        from each node into its own community (n,)."""
        n = labels.shape[0]
        h = onehot(labels, n)
        k_in = (self.w * (1.0 - jnp.eye(n))) @ h
        own = jnp.take_along_axis(k_in, labels[:, None], 1)[:, 0]
        return jnp.arange(n)[None, :], k_in, (k_in > 0) | (h > 0), own

    def at(self, x: jax.Array) -> jax.Array:
        """A node value (n,) on every candidate of the node."""
        return x[:, None]

    def row_max(self, x: jax.Array) -> jax.Array:
        return jnp.max(x, axis=1)

    def row_min(self, x: jax.Array) -> jax.Array:
        return jnp.min(x, axis=1)

    def relabel(self, labels: jax.Array) -> "_Matrix":
        """The graph of communities: h^T W h, links inside a community as its self-loop."""
        h = onehot(labels, labels.shape[0])
        return _Matrix(h.T @ self.w @ h)


class _Edges(NamedTuple):
    """A weighted graph as directed edges (E,) over nodes [0, n), both directions present,
    self-loops allowed (they count in a node's degree, not in its links)."""

    src: jax.Array
    dst: jax.Array
    w: jax.Array
    n: int

    def degree(self) -> jax.Array:
        return jax.ops.segment_sum(self.w, self.src, self.n)

    def into(self, labels: jax.Array):
        """`_Matrix.into` with one candidate per edge: its far end's community."""
        off = jnp.where(self.src != self.dst, self.w, 0.0)
        c, own = labels[self.dst], labels[self.src]
        link = off > 0
        k_in = _group_sum(self.src, jnp.where(link, c, self.n), off)
        return c, k_in, link, jax.ops.segment_sum(jnp.where(c == own, off, 0.0), self.src, self.n)

    def at(self, x: jax.Array) -> jax.Array:
        return x[self.src]

    def row_max(self, x: jax.Array) -> jax.Array:
        return jax.ops.segment_max(x, self.src, self.n)

    def row_min(self, x: jax.Array) -> jax.Array:
        return jax.ops.segment_min(x, self.src, self.n)

    def relabel(self, labels: jax.Array) -> "_Edges":
        """The graph of communities: every edge with both ends relabelled (self-loops included,
        as h^T A h has them)."""
        return _Edges(labels[self.src], labels[self.dst], self.w, self.n)


def _group_sum(k1: jax.Array, k2: jax.Array, v: jax.Array) -> jax.Array:
    """For each element e (E,), the sum of v over all elements with the same key (k1, k2): one
    sort, O(E log E) time and O(E) memory (no table over all key pairs)."""
    e = v.shape[0]
    s1, s2, vs, perm = jax.lax.sort((k1, k2, v, jnp.arange(e, dtype=jnp.int32)), num_keys=2)
    new = jnp.concatenate([jnp.ones((1,), bool), (s1[1:] != s1[:-1]) | (s2[1:] != s2[:-1])])
    seg = jnp.cumsum(new) - 1
    sums = jax.ops.segment_sum(vs, seg, e)[seg]
    return jnp.zeros_like(v).at[perm].set(sums)


def _local_moving(g: _Matrix | _Edges, labels: jax.Array, key: jax.Array, sweeps: int) -> jax.Array:
    """Louvain's local-moving phase, synchronous: each sweep a random half of the nodes move to
    the neighbouring community of largest modularity gain (moving half avoids swap cycles); ties
    go to the lowest community id."""
    n = labels.shape[0]
    k = g.degree()
    two_m = jnp.maximum(jnp.sum(k), 1e-12)

    def sweep(labels, key):
        tot = jax.ops.segment_sum(k, labels, n)  # (n,) degree of each community
        c, k_in, cand, k_in_own = g.into(labels)
        k_i, own = g.at(k), g.at(labels)
        score = jnp.where(cand, k_in - k_i * (tot[c] - k_i * (c == own)) / two_m, -jnp.inf)
        score_own = k_in_own - k * (tot[labels] - k) / two_m
        best = jnp.maximum(g.row_max(score), score_own)
        best_c = g.row_min(jnp.where(cand & (score == g.at(best)), c, n))
        best_c = jnp.where((score_own == best) & (labels < best_c), labels, best_c).astype(labels.dtype)
        move = (best - score_own > 1e-6) & jax.random.bernoulli(key, 0.5, (n,))
        return jnp.where(move, best_c, labels), None

    labels, _ = jax.lax.scan(sweep, labels, jax.random.split(key, sweeps))
    return labels


def detect_communities(adj: jax.Array, prev_labels: jax.Array, key: jax.Array, sweeps: int = 8, *,
                       pairs: Candidates | None = None) -> jax.Array:
    """Modularity-greedy community detection (two Louvain levels), warm-started from `prev_labels`.

    Level 1 moves robots between communities; level 2 moves whole communities (merging them)
    on the graph of communities; a last level-1 pass refines. Labels stay in [0, N). `adj`: the
    links on the slots of `pairs` (None: the (N, N) matrix over all pairs).
    """
    n, m = adj.shape
    if pairs is None or pairs.everyone:
        g = _Matrix(adj.astype(jnp.float32))
    else:
        src = jnp.repeat(jnp.arange(n, dtype=jnp.int32), m)
        dst = jnp.where(adj, pairs.idx, 0).ravel()  # padding points at node 0 with weight 0
        g = _Edges(src, dst, adj.ravel().astype(jnp.float32), n)
    k1, k2, k3 = jax.random.split(key, 3)
    labels = _local_moving(g, prev_labels, k1, sweeps)
    merged = _local_moving(g.relabel(labels), jnp.arange(n, dtype=labels.dtype), k2, sweeps)
    labels = merged[labels]
    return _local_moving(g, labels, k3, sweeps)
