"""The start of an episode: robots placed without overlap in their community's region, their
goals, and the world before it is first observed."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx import assignment, communication, features, layout
from commq_mjx.stages.state import World
from commq_mjx.stages.world_spec import WorldSpec


def placement(spec: WorldSpec, k_place: jax.Array, k_jit: jax.Array, k_head: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Random start poses (N, 2), (N,): each community's robots on distinct random cells of its
    region (`k_place`), jittered (`k_jit`), with random headings (`k_head`)."""
    cells, count = spec.places.cells, spec.places.cell_count
    width = cells.shape[1]
    starts = []
    for c, size in enumerate(spec.scenario.community_sizes):
        score = jnp.where(jnp.arange(width) < count[c], jax.random.uniform(jax.random.fold_in(k_place, c), (width,)),
                          jnp.inf)
        starts.append(cells[c][jnp.argsort(score)[:size]])
    pos = jnp.concatenate(starts, 0)
    jit = layout.PLACEMENT_JITTER
    pos = pos + jax.random.uniform(k_jit, pos.shape, minval=-jit, maxval=jit)
    heading = jax.random.uniform(k_head, (spec.num_robots,), minval=-jnp.pi, maxval=jnp.pi)
    return pos, heading


def assign_goals(spec: WorldSpec, pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each robot's goal place (N, 2) and formation rank (N,): within each task community,
    the assignment of its goal places with the least total squared travel (so the community
    keeps its arrangement: the robots in front take the places in front), never more total
    travel than index order."""
    m, goals, n = spec.places.members, spec.places.goals, spec.num_robots  # m: (K, n)
    real = m >= 0
    start = pos[jnp.maximum(m, 0)]  # (K, n, 2)
    places = goals[jnp.maximum(m, 0)]  # goal places by rank within the community
    both = real[:, :, None] & real[:, None, :]
    dist = jnp.where(both, jnp.linalg.norm(start[:, :, None] - places[:, None, :], axis=-1), jnp.inf)
    perm = assignment.assign(dist ** 2, guard=dist)  # (K, n): member p takes rank perm[p]
    idx = jnp.where(real, m, n)  # padding scatters out of range (dropped)
    goal = jnp.zeros_like(goals).at[idx].set(jnp.take_along_axis(places, perm[..., None], 1), mode="drop")
    rank = jnp.zeros((n,), jnp.int32).at[idx].set(perm.astype(jnp.int32), mode="drop")
    return goal, rank


def blank_world(spec: WorldSpec, key: jax.Array, pos: jax.Array, heading: jax.Array, goal: jax.Array | None = None,
                task_labels: jax.Array | None = None, rank: jax.Array | None = None) -> World:
    """The world at the given poses before its first observation (which fills what it sees);
    goals, task communities and formation ranks default to the task's."""
    n, s = spec.num_robots, spec.num_labels
    task_labels = spec.places.task_labels if task_labels is None else jnp.asarray(task_labels, jnp.int32)
    rank = features.rank_in_community(task_labels) if rank is None else jnp.asarray(rank, jnp.int32)
    goal = spec.places.goals if goal is None else jnp.asarray(goal, jnp.float32)
    zeros, false = jnp.zeros((n,)), jnp.zeros((n,), bool)
    return World(
        goal=goal, task_labels=task_labels, rank=rank, start_pos=pos, step=jnp.zeros((), jnp.int32),
        pos=pos, heading=heading, vel=jnp.zeros((n, 2)), omega=zeros, goal_dist=zeros,
        labels=task_labels if spec.assigned else jnp.arange(n, dtype=jnp.int32),
        priority=jnp.zeros((s,)), place=pos, community_vel=jnp.zeros((n, 2)), exchange=communication.Exchange.empty(s),
        conflict=false, collide=false,  # the first observation puts what it kept here
        yield_timer=jnp.zeros((n,), jnp.int32), waited=jnp.zeros((n,), jnp.int32), held=false, surfaces=None,
        path_length=zeros, arrived=false, arrival_step=jnp.full((n,), -1, jnp.int32), time_up=jnp.zeros((), bool),
        potential=zeros, robot_reward=zeros, state_index=jnp.zeros((n,), jnp.int32), rng=key)
