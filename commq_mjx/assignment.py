"""Assigning robots to places so that total travel is small (pure JAX, fixed shapes).

Costs are batched square blocks (..., n, n): cost[i, j] of giving robot i place j; `inf` marks
padding (a block smaller than n) and forbidden pairs. `assign` is greedy (take the cheapest
remaining pair, n times), then improved by pairwise swaps (each swap that lowers the total is
taken, best first), and finally never worse than the identity assignment (index order), which
it is checked against. With squared distances as the cost, a community that translates keeps its
arrangement (the robots in front take the places in front), so no robot has to pass through
members already parked at their goals.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def total_cost(cost: jax.Array, perm: jax.Array) -> jax.Array:
    """(...,) sum over robots of cost[i, perm[i]], padding (inf) counted as 0."""
    c = jnp.take_along_axis(cost, perm[..., None], -1)[..., 0]
    return jnp.sum(jnp.where(jnp.isfinite(c), c, 0.0), -1)


def _greedy(cost: jax.Array) -> jax.Array:
    n = cost.shape[-1]

    def take(carry, _):
        c, perm = carry
        flat = jnp.argmin(c.reshape(-1))
        i, j = flat // n, flat % n
        ok = jnp.isfinite(c[i, j])
        perm = jnp.where(ok, perm.at[i].set(j), perm)
        c = jnp.where(ok, c.at[i, :].set(jnp.inf).at[:, j].set(jnp.inf), c)
        return (c, perm), None

    (_, perm), _ = jax.lax.scan(take, (cost, jnp.arange(n)), None, length=n)
    return perm


def _swaps(cost: jax.Array, perm: jax.Array, iters: int) -> jax.Array:
    def step(perm, _):
        own = jnp.take_along_axis(cost, perm[:, None], 1)[:, 0]  # (n,)
        cross = cost[:, perm]  # cross[i, j] = cost of robot i taking j's place
        gain = own[:, None] + own[None, :] - cross - cross.T
        gain = jnp.where(jnp.isfinite(gain), gain, -jnp.inf)
        flat = jnp.argmax(gain.reshape(-1))
        i, j = flat // perm.shape[0], flat % perm.shape[0]
        swapped = perm.at[i].set(perm[j]).at[j].set(perm[i])
        return jnp.where(gain[i, j] > 1e-6, swapped, perm), None

    perm, _ = jax.lax.scan(step, perm, None, length=iters)
    return perm


def assign(cost: jax.Array, swap_iters: int | None = None, guard: jax.Array | None = None) -> jax.Array:
    """perm (..., n): robot i of each block takes place perm[i]. Its total `cost` (and total
    `guard`, when given: e.g. the travelled distance when `cost` is its square) is never above
    that of index order: where it would be, index order is kept."""
    n = cost.shape[-1]
    iters = n if swap_iters is None else swap_iters
    guard = cost if guard is None else guard

    def one(c, g):
        perm = _swaps(c, _greedy(c), iters)
        ident = jnp.arange(n)
        ok = (total_cost(c, perm) <= total_cost(c, ident)) & (total_cost(g, perm) <= total_cost(g, ident))
        return jnp.where(ok, perm, ident)

    flat = lambda x: x.reshape((-1, n, n))
    return jax.vmap(one)(flat(cost), flat(guard)).reshape(cost.shape[:-1])
