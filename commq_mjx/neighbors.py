"""The one neighbour structure behind every pairwise quantity: for each robot its candidate
neighbours, (N, K) slots with a validity mask. Every graph, contact, conflict and filter term is
written once against it; the two ways of filling it are the cases of one type.

All pairs (`all_pairs`, `scenario.neighbors all_pairs`): K = N, slot j of every row is robot j and
every slot but the robot's own is valid. Nothing is gathered: a slot attribute is the (N,)
array broadcast along the rows, so each quantity stays the (N, N) broadcast it always was.

A uniform grid (`candidates`, `scenario.neighbors grid`): O(N K) work and memory instead of
O(N^2). Cells are squares of side >= the query radius, so every robot within that radius of
robot i lies in i's cell or one of the 8 around it. Robots are sorted by cell; a cell holds at
most `capacity` of them (the lowest robot indices first), and any beyond that are left out of
every robot's candidates and counted in `Candidates.overflow`. Robot i's candidates are the
K = 9 * capacity slots of those 9 cells; each holds one index into the cell-sorted robots
(`src`), so each candidate attribute is a single gather (`take`).

In both, p_i - p_j is kept as separate x / y arrays (faster on the CPU than (N, K, 2) arrays:
docs/BENCHMARKS.md, "Speed notes behind the code") and invalid slots (i itself, padding) sit FAR
away, beyond every range.
Everything is pure JAX over one world. `scenario.neighbors auto` (the default) takes all pairs
below the cut `config.AUTO_GRID_FROM` holds for the JAX backend in use and the grid from there on
(each backend's crossover: docs/BENCHMARKS.md, "where scenario.neighbors auto switches").
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

NEIGHBOURHOOD = 9  # a cell and the 8 around it
FAR = 1e6  # metres: where invalid slots sit, beyond every range (finite, so no inf - inf)


@dataclasses.dataclass(frozen=True)
class Grid:
    """A static uniform grid over [0, arena]^2: `cells` per side of side `size` (>= `reach`, the
    radius it serves), each holding at most `capacity` robots."""

    cells: int
    size: float
    capacity: int
    reach: float

    @classmethod
    def covering(cls, arena: float, radius: float, capacity: int) -> "Grid":
        """The finest grid over the arena whose cells are at least `radius` wide."""
        if not (radius > 0 and arena > 0 and capacity >= 1):
            raise ValueError(f"grid of radius {radius}, arena {arena}, capacity {capacity} is invalid: "
                             "allowed radius > 0, arena > 0, capacity >= 1")
        cells = max(int(math.floor(arena / radius)), 1)
        size = arena / cells
        if size < radius:  # floating-point rounding at an exact multiple
            cells = max(cells - 1, 1)
            size = arena / cells
        return cls(cells=cells, size=float(size), capacity=int(capacity), reach=float(radius))

    @property
    def width(self) -> int:
        """K: candidate slots per robot."""
        return NEIGHBOURHOOD * self.capacity


@struct.dataclass
class Candidates:
    """Per robot its candidate neighbours, (N, K) slots (see the module docstring)."""

    dx: jax.Array | None  # (N, K) x_i - x_j; None: a structure without positions (`all_pairs_of`)
    dy: jax.Array | None  # (N, K) y_i - y_j
    dist: jax.Array | None  # (N, K) |p_i - p_j|, FAR at invalid slots
    src: jax.Array | None  # grid: (N, K) int32 each slot's place in the cell order, N at padding and at i
    order: jax.Array | None  # grid: (N,) robot indices sorted by cell
    rank: jax.Array | None  # grid: (N,) each robot's place in that order
    extra: tuple  # the (N, K) attributes asked for with the positions (`take`'s form)
    overflow: jax.Array  # () int32 robots beyond their cell's capacity (0 over all pairs)
    size: int = struct.field(pytree_node=False)  # N
    reach: float = struct.field(pytree_node=False)  # every robot nearer than this has a slot

    @property
    def everyone(self) -> bool:
        """All pairs: slot j is robot j in every row, at every step."""
        return self.src is None

    @property
    def valid(self) -> jax.Array:
        """(N, K) bool: the slot holds another robot."""
        if self.everyone:
            return ~jnp.eye(self.size, dtype=bool)
        return self.src < self.size

    @property
    def idx(self) -> jax.Array:
        """(N, K) int32 robot index of each slot (N at the grid's padding)."""
        if self.everyone:
            return jnp.broadcast_to(jnp.arange(self.size, dtype=jnp.int32)[None, :], (self.size, self.size))
        return self._robot(self.src)

    def _robot(self, src: jax.Array) -> jax.Array:
        """The robot index at places `src` of the cell order (N at padding)."""
        return jnp.concatenate([self.order, jnp.full((1,), self.size, jnp.int32)])[src]

    def slot_robot(self, slot: jax.Array) -> jax.Array:
        """(N,) the robot in slot `slot` (N,) of each row (N at padding)."""
        if self.everyone:
            return slot
        return self._robot(jnp.take_along_axis(self.src, slot[:, None], 1)[:, 0])

    @property
    def later(self) -> jax.Array:
        """(N, K) bool: valid slots whose robot comes after i (in robot order over all pairs, in
        cell order on the grid), so that counting only these counts each unordered pair once."""
        if self.everyone:
            return jnp.triu(jnp.ones((self.size, self.size), bool), 1)
        return self.valid & (self.src > self.rank[:, None])

    def counts(self, *masks: jax.Array) -> jax.Array:
        """Per robot the true slots of each (N, K) mask: (N, len(masks)) int32 (`slot_counts`)."""
        return slot_counts(*masks)

    def pair_uniform(self, key: jax.Array) -> jax.Array:
        """(N, K) one uniform draw per unordered pair, the same from both ends (a dropped link
        stays symmetric). Over all pairs one (N, N) draw mirrored; on the grid one draw per pair
        index, so no (N, N) array is made."""
        n = self.size
        if self.everyone:
            u = jnp.triu(jax.random.uniform(key, (n, n)), 1)
            return u + u.T
        return pair_uniform(key, jnp.arange(n)[:, None], self.idx, n)


def take(c: Candidates, *xs_and_fills):
    """Attributes of every candidate: take(c, x, fill) -> (N, K, ...), `fill` at invalid slots;
    take(c, x1, fill1, x2, fill2, ...) returns a tuple. On the grid several (N,) arrays come in
    one gather (packed as float32 columns: integers below 2^24 are exact), padding slots pointing
    at one extra entry holding the fill; over all pairs x_j is x broadcast along the rows."""
    xs, fills = xs_and_fills[0::2], xs_and_fills[1::2]
    if c.everyone:
        own = jnp.eye(c.size, dtype=bool)
        got = tuple(jnp.where(own.reshape(own.shape + (1,) * (x.ndim - 1)), jnp.asarray(fill, x.dtype), x[None])
                    for x, fill in zip(xs, fills))
        return got[0] if len(xs) == 1 else got
    if len(xs) == 1:
        x, fill = xs[0], fills[0]
        table = jnp.concatenate([x[c.order], jnp.full((1,) + x.shape[1:], fill, x.dtype)], 0)
        return table[c.src]
    cols = [jnp.concatenate([x[c.order].astype(jnp.float32), jnp.full((1,), fill, jnp.float32)]) for x, fill in
            zip(xs, fills)]
    # one gather of rows, not one per column (docs/BENCHMARKS.md, "Speed notes behind the code")
    got = jnp.stack(cols, -1)[c.src]
    return tuple(got[..., k].astype(x.dtype) for k, x in enumerate(xs))


def _with_extra(c: Candidates, extra: tuple) -> Candidates:
    if not extra:
        return c
    got = take(c, *[v for pair in extra for v in pair])
    return c.replace(extra=(got,) if len(extra) == 1 else got)


def all_pairs_of(n: int) -> Candidates:
    """Every robot a candidate of every other, without positions: the structure of a graph
    given as an (N, N) matrix."""
    return Candidates(dx=None, dy=None, dist=None, src=None, order=None, rank=None, extra=(),
                      overflow=jnp.zeros((), jnp.int32), size=n, reach=math.inf)


def all_pairs(pos: jax.Array, extra: tuple = ()) -> Candidates:
    """Every robot a candidate of every other (N, N), with the pair geometry of `pos` (N, 2);
    `extra`: pairs (x (N,), fill) of attributes for `Candidates.extra`."""
    n = pos.shape[0]
    dx, dy = pos[:, 0, None] - pos[None, :, 0], pos[:, 1, None] - pos[None, :, 1]
    dist = jnp.where(jnp.eye(n, dtype=bool), FAR, jnp.sqrt(dx * dx + dy * dy + 1e-12))
    return _with_extra(all_pairs_of(n).replace(dx=dx, dy=dy, dist=dist), extra)


def _cells(pos: jax.Array, grid: Grid) -> jax.Array:
    """(N, 2) int32 cell coordinates; positions outside the arena (or NaN) clip into the border
    cells, which keeps every pair within the radius in neighbouring cells."""
    c = jnp.floor(pos / grid.size)
    c = jnp.where(jnp.isfinite(c), c, 0.0)
    return jnp.clip(c, 0, grid.cells - 1).astype(jnp.int32)


def _sources(xy: jax.Array, grid: Grid):
    """The cell-sorted order, each robot's rank in it, each slot's place in it (N, K) (N at
    padding and at the robot itself) and the overflow: slot r of neighbour cell k is that
    cell's r-th robot."""
    n, cap, g = xy.shape[0], grid.capacity, grid.cells
    cell = xy[:, 0] * g + xy[:, 1]
    order = jnp.argsort(cell, stable=True).astype(jnp.int32)
    count = jax.ops.segment_sum(jnp.ones((n,), jnp.int32), cell, g * g)
    first = jnp.cumsum(count) - count  # a cumulative sum, not a search: O(cells) with no loop
    d = jnp.arange(-1, 2)
    nx, ny = xy[:, 0, None, None] + d[None, :, None], xy[:, 1, None, None] + d[None, None, :]
    inside = ((nx >= 0) & (nx < g) & (ny >= 0) & (ny < g)).reshape(n, NEIGHBOURHOOD)
    nbr = jnp.clip(nx * g + ny, 0, g * g - 1).reshape(n, NEIGHBOURHOOD)
    held = jnp.where(inside, jnp.minimum(count[nbr], cap), 0)  # (N, 9) robots each cell shows
    r = jnp.arange(cap)
    src = jnp.where(r < held[:, :, None], first[nbr][:, :, None] + r, n).reshape(n, grid.width)
    rank = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    src = jnp.where(src == rank[:, None], n, src)
    return order, rank, src, jnp.sum(jnp.maximum(count - cap, 0))


def candidates(pos: jax.Array, grid: Grid, extra: tuple = ()) -> Candidates:
    """Every robot's candidate neighbours on `grid` (see the module docstring); `extra`: pairs
    (x (N,), fill) of attributes gathered in the same gather as the positions."""
    order, rank, src, overflow = _sources(_cells(pos, grid), grid)
    c = Candidates(dx=None, dy=None, dist=None, src=src, order=order, rank=rank, extra=(), overflow=overflow,
                   size=pos.shape[0], reach=grid.reach)
    got = take(c, pos[:, 0], FAR, pos[:, 1], FAR, *[v for pair in extra for v in pair])
    dx, dy = pos[:, 0, None] - got[0], pos[:, 1, None] - got[1]
    dist = jnp.sqrt(dx * dx + dy * dy + 1e-12)  # `all_pairs`' formula: both agree to rounding
    return c.replace(dx=dx, dy=dy, dist=dist, extra=tuple(got[2:]))


def nearest(c: Candidates) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Each robot's nearest candidate within `c.reach`: the distance (N,) (inf: none), its robot
    index (N,) and p_j - p_i (N, 2)."""
    dist, slot = argmin_last(c.dist)  # invalid slots sit FAR away
    at = lambda a: jnp.take_along_axis(a, slot[:, None], 1)[:, 0]
    vec = -jnp.stack([at(c.dx), at(c.dy)], -1)
    return jnp.where(dist < c.reach, dist, jnp.inf), c.slot_robot(slot), vec


@dataclasses.dataclass(frozen=True)
class Neighbourhood:
    """Where a world looks for its pairs, at two reaches: `near` (contacts, conflicts, the safety
    filter, steering, formation repulsion) and `far` (the communication graph), each on its own
    grid, or both over all pairs (no grids)."""

    near_grid: Grid | None = None
    far_grid: Grid | None = None

    @property
    def everyone(self) -> bool:
        return self.near_grid is None

    def near(self, pos: jax.Array, extra: tuple = ()) -> Candidates:
        return all_pairs(pos, extra) if self.everyone else candidates(pos, self.near_grid, extra)

    def far(self, pos: jax.Array, extra: tuple = ()) -> Candidates:
        return all_pairs(pos, extra) if self.everyone else candidates(pos, self.far_grid, extra)


def argmin_last(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(min, first index of it) over the last axis, as jnp.argmin picks it, by two plain
    reductions: the variadic (value, index) reduce of jnp.argmin is slower on the CPU
    (docs/BENCHMARKS.md, "Speed notes behind the code")."""
    low = jnp.min(x, axis=-1)
    m = x.shape[-1]
    first = jnp.min(jnp.where(x == low[..., None], jnp.arange(m, dtype=jnp.int32), m), axis=-1)
    return low, jnp.minimum(first, m - 1)  # an all-NaN row: index m - 1


def slot_counts(*masks: jax.Array) -> jax.Array:
    """Per robot the count of true slots of each (N, M) bool mask: (N, len(masks)) int32. The
    masks are packed into the bit fields of int32 words (each field wide enough for M), so that
    several counts cost one reduction over the slots instead of one each."""
    n, m = masks[0].shape
    bits = max(int(m).bit_length(), 1)
    per_word = max(31 // bits, 1)
    out = []
    for w in range(0, len(masks), per_word):
        group = masks[w:w + per_word]
        word = sum(g.astype(jnp.int32) << (bits * k) for k, g in enumerate(group))
        total = jnp.sum(word, axis=1)
        out += [(total >> (bits * k)) & ((1 << bits) - 1) for k in range(len(group))]
    return jnp.stack(out, -1)


def pair_uniform(key: jax.Array, i: jax.Array, j: jax.Array, n: int) -> jax.Array:
    """A uniform draw per unordered pair {i, j} (any shape): the same for (i, j) and (j, i), so a
    per-pair random event (a dropped link) is symmetric without an (N, N) array of draws."""
    i, j = jnp.broadcast_arrays(i, j)
    lo, hi = jnp.minimum(i, j), jnp.maximum(i, j)
    pair = (lo * (n + 1) + hi).astype(jnp.uint32)
    keys = jax.vmap(lambda p: jax.random.fold_in(key, p))(pair.ravel())
    return jax.vmap(lambda k: jax.random.uniform(k))(keys).reshape(i.shape)
