"""Stage 6, episode: arrivals, the time limit, the path so far; and the metrics a world reports
(`env/...`, `reward/...`), each key once beside its value."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx import communication, metrics, reward
from commq_mjx.stages.state import Communities, Outcome, PairEvents, World
from commq_mjx.stages.world_spec import WorldSpec


def arrivals(spec: WorldSpec, prev: World, w: World) -> jax.Array:
    """(N,) bool robots that reached their goal at this step."""
    return ~prev.arrived & (w.goal_dist < spec.scenario.goal_radius)


def advance(spec: WorldSpec, prev: World, w: World, arrived_now: jax.Array, robot_reward: jax.Array):
    """The world with the episode's bookkeeping after this step, and `done` (a float scalar, as
    Brax has it): every robot has arrived, or the time limit (the task's; resets are the loop's,
    `training.make_chunk`, which draws them once per chunk)."""
    arrived = prev.arrived | arrived_now
    all_arrived = jnp.all(arrived)
    time_up = w.step >= spec.episode_steps
    w = w.replace(path_length=prev.path_length + jnp.linalg.norm(w.pos - prev.pos, axis=-1), arrived=arrived,
                  arrival_step=jnp.where(arrived_now, w.step, prev.arrival_step), time_up=time_up & ~all_arrived,
                  robot_reward=robot_reward)
    return w, (all_arrived | time_up).astype(jnp.float32)


# ----------------------------------------------------------------------------- metrics
def _count(x: jax.Array) -> jax.Array:
    return jnp.sum(x).astype(jnp.float32)


# The metrics a step adds to the pair and graph metrics (which reset reports too): step reports
# these, reset reports them as zeros.
STEP_METRICS = {
    "env/obstacle_contacts": lambda o: _count(o.events.touching_obstacle),
    "env/wall_contacts": lambda o: _count(o.events.touching_wall),
    "env/arrivals": lambda o: _count(o.arrived_now),
    "env/arrived_fraction": lambda o: jnp.mean(o.arrived.astype(jnp.float32)),
    "env/nonfinite_commands": lambda o: _count(o.commands.nonfinite),
    **{f"reward/{k}": (lambda o, k=k: jnp.mean(o.terms[k])) for k in reward.TERMS},
}
FILTER_METRICS = {  # with the safety filter on
    "env/filter_interventions": lambda o: _count(o.commands.held),
    "env/filter_speed_cut": lambda o: jnp.sum(o.commands.filter_cut),
    "env/filter_waiting": lambda o: _count(o.commands.waiting),
}


def step_metrics(spec: WorldSpec) -> dict:
    """Key -> value from the step's `Outcome`, for the metrics a step adds."""
    return {**STEP_METRICS, **(FILTER_METRICS if spec.control.safety_filter else {})}


def outcome_metrics(spec: WorldSpec, out: Outcome | None) -> dict:
    """The step's own metrics (zeros at reset, `out` None)."""
    return {k: jnp.zeros(()) if out is None else f(out) for k, f in step_metrics(spec).items()}


def pair_metrics(spec: WorldSpec, w: World, c: Communities, pe: PairEvents, exchange_now: jax.Array) -> dict:
    """Contacts, conflicts, formation, the graph and its messages, and the grids' overflow."""
    s = spec.num_labels
    near_over = pe.pairs.overflow.astype(jnp.float32)
    up = lambda k: jnp.sum(pe.counts[f"upper_{k}"]).astype(jnp.float32)  # exact: integer counts
    msgs = communication.message_counts(c.adj, c.labels, s, exchange_now, nbr_labels=c.nbr_labels)
    _, bridge_robots = communication.bridges(c.adj, c.labels, nbr_labels=c.nbr_labels)
    return {
        "env/collisions": up("collide"),
        "env/collisions_within": up("collide_within"),
        "env/collisions_between": up("collide") - up("collide_within"),
        "env/collision_onsets": up("onset"),
        "env/collision_onsets_within": up("onset_within"),
        "env/collision_onsets_between": up("onset") - up("onset_within"),
        "env/conflicts": up("conflict"),
        "env/conflict_onsets": up("conflict_onset"),
        "env/formation_error": metrics.formation_error(w.pos, c.labels, c.offsets, s),
        "env/mean_goal_distance": jnp.mean(w.goal_dist),
        "env/grid_overflow": near_over + c.pairs.overflow.astype(jnp.float32),
        "env/grid_overflow_near": near_over,
        "env/min_separation": jnp.min(pe.nearest),  # the nearest-robot distances
        "env/modularity": communication.modularity(c.adj, c.labels, s, nbr_labels=c.nbr_labels),
        "env/num_communities": jnp.sum(c.counts > 0).astype(jnp.float32),
        "env/bridge_robots": jnp.sum(bridge_robots).astype(jnp.float32),
        "env/messages_community": msgs["community"],
        "env/messages_all_neighbours": msgs["all_neighbours"],
        "env/messages_all_to_all": msgs["all_to_all"],
    }
