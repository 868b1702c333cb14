"""A uniform grid over the arena for range-limited pair queries: O(N K) work and memory instead
of the all-pairs O(N^2).

Cells are squares of side >= the query radius, so every robot within that radius of robot i
lies in i's cell or one of the 8 around it. Robots are sorted by cell; a cell holds at most
`capacity` of them (the lowest robot indices first), and any beyond that are left out of every
robot's candidates and counted in `Candidates.overflow`. Robot i's candidates are the (N, M =
9 * capacity) slots of those 9 cells: robot indices padded with N (one past the last robot), with
p_i - p_j and the distance (inf at padding and at i itself).

Candidate attributes are gathered as 9 contiguous slices per robot from the cell-sorted arrays
(`take`), and pair geometry is kept as separate x / y arrays: on the CPU both are several times
faster than element gathers and (N, M, 2) arrays. Everything is pure JAX over one world.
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

    idx: jax.Array  # (N, M) int32 robot index, N at padding and at the robot itself
    dx: jax.Array  # (N, M) x_i - x_j (0 at padding)
    dy: jax.Array  # (N, M) y_i - y_j
    dist: jax.Array  # (N, M) |p_i - p_j| (inf at padding)
    start: jax.Array  # (N, 9) offset of each of the 9 cells in the cell-sorted robot order
    order: jax.Array  # (N,) robot indices sorted by cell
    overflow: jax.Array  # () int32 robots beyond their cell's capacity

    @property
    def valid(self) -> jax.Array:
        return self.idx < self.idx.shape[0]


def _cells(pos: jax.Array, grid: Grid) -> jax.Array:
    """(N, 2) int32 cell coordinates; positions outside the arena (or NaN) clip into the border
    cells, which keeps every pair within the radius in neighbouring cells."""
    c = jnp.floor(pos / grid.size)
    c = jnp.where(jnp.isfinite(c), c, 0.0)
    return jnp.clip(c, 0, grid.cells - 1).astype(jnp.int32)


def _slices(sorted_x: jax.Array, start: jax.Array, width: int) -> jax.Array:
    """(N, 9, width, ...) slices of `sorted_x` (padded by `width` at its end) at `start` (N, 9)."""
    take = lambda s: jax.lax.dynamic_slice_in_dim(sorted_x, s, width, 0)
    return jax.vmap(jax.vmap(take))(start)


def take(c: Candidates, x: jax.Array, fill) -> jax.Array:
    """x (N, ...) of every candidate: (N, M, ...), `fill` at padding slots."""
    n, cap = x.shape[0], c.idx.shape[1] // NEIGHBOURHOOD
    xs = jnp.concatenate([x[c.order], jnp.full((cap,) + x.shape[1:], fill, x.dtype)], 0)
    out = _slices(xs, c.start, cap).reshape((n, c.idx.shape[1]) + x.shape[1:])
    mask = c.valid.reshape(c.valid.shape + (1,) * (x.ndim - 1))
    return jnp.where(mask, out, jnp.asarray(fill, x.dtype))


def candidates(pos: jax.Array, grid: Grid) -> Candidates:
    """Every robot's candidate neighbours on `grid` (see the module docstring)."""
    n, cap, g = pos.shape[0], grid.capacity, grid.cells
    xy = _cells(pos, grid)
    cell = xy[:, 0] * g + xy[:, 1]
    order = jnp.argsort(cell, stable=True).astype(jnp.int32)
    first = jnp.searchsorted(cell[order], jnp.arange(g * g + 1), side="left").astype(jnp.int32)
    count = first[1:] - first[:-1]
    d = jnp.arange(-1, 2)
    nx, ny = xy[:, 0, None, None] + d[None, :, None], xy[:, 1, None, None] + d[None, None, :]
    inside = ((nx >= 0) & (nx < g) & (ny >= 0) & (ny < g)).reshape(n, NEIGHBOURHOOD)
    nbr = jnp.clip(nx * g + ny, 0, g * g - 1).reshape(n, NEIGHBOURHOOD)
    start = first[nbr]
    held = jnp.where(inside, jnp.minimum(count[nbr], cap), 0)  # (N, 9) robots each cell shows
    slot_ok = (jnp.arange(cap)[None, None, :] < held[:, :, None]).reshape(n, grid.width)
    pad = lambda a, v: jnp.concatenate([a[order], jnp.full((cap,), v, a.dtype)])
    idx = _slices(pad(jnp.arange(n, dtype=jnp.int32), n), start, cap).reshape(n, grid.width)
    idx = jnp.where(slot_ok & (idx != jnp.arange(n)[:, None]), idx, n)
    ok = idx < n
    xj = _slices(pad(pos[:, 0], 0.0), start, cap).reshape(n, grid.width)
    yj = _slices(pad(pos[:, 1], 0.0), start, cap).reshape(n, grid.width)
    dx = jnp.where(ok, pos[:, 0, None] - xj, 0.0)
    dy = jnp.where(ok, pos[:, 1, None] - yj, 0.0)
    # the all-pairs distance's formula (network.pairwise_distance), so both paths agree bit for bit
    dist = jnp.where(ok, jnp.sqrt(dx * dx + dy * dy + 1e-12), jnp.inf)
    overflow = jnp.sum(jnp.maximum(count - cap, 0))
    return Candidates(idx=idx, dx=dx, dy=dy, dist=dist, start=start, order=order, overflow=overflow)


def pair_uniform(key: jax.Array, i: jax.Array, j: jax.Array, n: int) -> jax.Array:
    """A uniform draw per unordered pair {i, j} (any shape): the same for (i, j) and (j, i), so a
    per-pair random event (a dropped link) is symmetric without an (N, N) array of draws."""
    i, j = jnp.broadcast_arrays(i, j)
    lo, hi = jnp.minimum(i, j), jnp.maximum(i, j)
    pair = (lo * (n + 1) + hi).astype(jnp.uint32)
    keys = jax.vmap(lambda p: jax.random.fold_in(key, p))(pair.ravel())
    return jax.vmap(lambda k: jax.random.uniform(k))(keys).reshape(i.shape)
