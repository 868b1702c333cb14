"""A uniform grid over the arena for range-limited pair queries: O(N K) work and memory instead
of the all-pairs O(N^2).

Cells are squares of side >= the query radius, so every robot within that radius of robot i
lies in i's cell or one of the 8 around it. Robots are sorted by cell; a cell holds at most
`capacity` of them (the lowest robot indices first), and any beyond that are left out of every
robot's candidates and counted in `Candidates.overflow`. Robot i's candidates are the (N, M =
9 * capacity) slots of those 9 cells: robot indices padded with N (one past the last robot), with
p_i - p_j and the distance (padding sits FAR away, beyond every range).

Every slot holds one index into the cell-sorted robots (`src`), so each candidate attribute is a
single gather (`take`); pair geometry is kept as separate x / y arrays, several times faster on
the CPU than (N, M, 2) arrays. Everything is pure JAX over one world.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

NEIGHBOURHOOD = 9  # a cell and the 8 around it


@dataclasses.dataclass(frozen=True)
class Grid:
    """A static uniform grid over [0, arena]^2: `cells` per side of side `size` (>= the radius it
    serves), each holding at most `capacity` robots."""

    cells: int
    size: float
    capacity: int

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
        return cls(cells=cells, size=float(size), capacity=int(capacity))

    @property
    def width(self) -> int:
        """M: candidate slots per robot."""
        return NEIGHBOURHOOD * self.capacity


@struct.dataclass
class Candidates:
    """Per robot the robots of its cell and the 8 around it, (N, M) slots."""

    dx: jax.Array  # (N, M) x_i - x_j (x_i - FAR at padding)
    dy: jax.Array  # (N, M) y_i - y_j
    dist: jax.Array  # (N, M) |p_i - p_j|, beyond any range at padding
    src: jax.Array  # (N, M) int32 each slot's place in the cell-sorted order, N at padding and at i
    order: jax.Array  # (N,) robot indices sorted by cell
    rank: jax.Array  # (N,) each robot's place in that order
    extra: tuple  # the (N, M) attributes asked for with the positions (`candidates`)
    overflow: jax.Array  # () int32 robots beyond their cell's capacity

    @property
    def valid(self) -> jax.Array:
        return self.src < self.src.shape[0]

    @property
    def idx(self) -> jax.Array:
        """(N, M) int32 robot index of each slot, N at padding (one more gather)."""
        return self.robot(self.src)

    def robot(self, src: jax.Array) -> jax.Array:
        """The robot index at places `src` of the cell order (N at padding)."""
        return jnp.concatenate([self.order, jnp.full((1,), self.order.shape[0], jnp.int32)])[src]

    @property
    def later(self) -> jax.Array:
        """(N, M) bool: the slot's robot comes after i in the cell order, so that counting only
        these counts each unordered pair once."""
        return self.valid & (self.src > self.rank[:, None])


FAR = 1e6  # metres: where padding slots sit, beyond every range (finite, so no inf - inf)


def _cells(pos: jax.Array, grid: Grid) -> jax.Array:
    """(N, 2) int32 cell coordinates; positions outside the arena (or NaN) clip into the border
    cells, which keeps every pair within the radius in neighbouring cells."""
    c = jnp.floor(pos / grid.size)
    c = jnp.where(jnp.isfinite(c), c, 0.0)
    return jnp.clip(c, 0, grid.cells - 1).astype(jnp.int32)


def take(c: Candidates, *xs_and_fills):
    """Attributes of every candidate: take(c, x, fill) -> (N, M, ...), `fill` at padding slots;
    take(c, x1, fill1, x2, fill2, ...) gathers several (N,) arrays in one gather (packed as
    float32 columns: integers below 2^24 are exact) and returns a tuple. Padding slots point at
    one extra entry holding the fill."""
    xs, fills = xs_and_fills[0::2], xs_and_fills[1::2]
    if len(xs) == 1:
        x, fill = xs[0], fills[0]
        table = jnp.concatenate([x[c.order], jnp.full((1,) + x.shape[1:], fill, x.dtype)], 0)
        return table[c.src]
    cols = [jnp.concatenate([x[c.order].astype(jnp.float32), jnp.full((1,), fill, jnp.float32)]) for x, fill in
            zip(xs, fills)]
    got = jnp.stack(cols, -1)[c.src]  # one gather of rows: about the cost of one column on the CPU
    return tuple(got[..., k].astype(x.dtype) for k, x in enumerate(xs))


def _sources(xy: jax.Array, grid: Grid):
    """The cell-sorted order, each robot's rank in it, each slot's place in it (N, M) (N at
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
    (x (N,), fill) of attributes gathered in the same gather as the positions (`Candidates.extra`)."""
    order, rank, src, overflow = _sources(_cells(pos, grid), grid)
    c = Candidates(dx=src, dy=src, dist=src, src=src, order=order, rank=rank, extra=(), overflow=overflow)
    got = take(c, pos[:, 0], FAR, pos[:, 1], FAR, *[v for pair in extra for v in pair])
    dx, dy = pos[:, 0, None] - got[0], pos[:, 1, None] - got[1]
    # the all-pairs distance's formula (network.pairwise_distance): both paths agree to rounding
    dist = jnp.sqrt(dx * dx + dy * dy + 1e-12)
    return c.replace(dx=dx, dy=dy, dist=dist, extra=tuple(got[2:]))


def argmin_last(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(min, first index of it) over the last axis, as jnp.argmin picks it, by two plain
    reductions: the variadic (value, index) reduce of jnp.argmin is several times slower on
    the CPU."""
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
