"""The learner protocol: what the training loop gives a learner and what it gets back.

A learner is an `Agent`: pure `init / act / update / epsilon` functions over a learner state
pytree of its own, built by a factory `make(learner_config, spec)`. It sees arrays only (an
`Observation`, a `Transition`), never the environment or the loop, so it can be checked on any
batched discrete-action problem. Arrays carry the robots on their last batch axis: (..., N).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax


class EnvSpec(NamedTuple):
    """What a learner needs to know of the world it acts in."""

    num_robots: int
    num_actions: int
    num_states: int  # size of the discrete state (tabular index range)
    observation_size: int  # length of the continuous observation
    arena_size: float = 50.0  # metres (the observation's distance scale)
    max_speed: float = 1.0  # m/s
    max_turn_rate: float = 1.0  # rad/s


class Observation(NamedTuple):
    """What each robot perceives: the continuous observation and its discretized index."""

    features: jax.Array  # (..., N, D) float
    state: jax.Array  # (..., N) int32 in [0, num_states)


class Transition(NamedTuple):
    """One batched step of experience, every field (..., N, ...)."""

    obs: Observation
    a: jax.Array
    r: jax.Array
    next_obs: Observation
    terminal: jax.Array  # reached the goal in this step: no bootstrap
    mask: jax.Array  # the robot was still active (had not arrived before this step)


class Agent(NamedTuple):
    """A learner as pure functions (configs closed over, so they are static under jit)."""

    name: str
    describe: str  # one line for the start of a run: what the learner sees and holds
    init: Callable[[jax.Array], Any]  # key -> learner state
    # (state, obs, key, greedy) -> (..., N) int32 action indices, or (..., N, 2) float (v, omega)
    # commands (a scripted policy); the env takes either
    act: Callable[[Any, Observation, jax.Array, bool], jax.Array]
    update: Callable[[Any, Transition], tuple[Any, dict]]  # -> (state, metrics)
    epsilon: Callable[[Any], jax.Array]  # state -> current exploration rate
    learns: bool = True  # False: a fixed policy (its training run is one chunk, for the record)


def linear_epsilon(start: float, end: float, decay_steps: int, step: jax.Array) -> jax.Array:
    """Linear decay from `start` to `end` over `decay_steps`, constant afterwards."""
    import jax.numpy as jnp

    if decay_steps is None:
        raise ValueError("learner.eps_decay_steps is unresolved: build the learner from config.resolve(run)")
    frac = jnp.clip(step / decay_steps, 0.0, 1.0)
    return start + frac * (end - start)


def epsilon_greedy(best: jax.Array, eps: jax.Array, num_actions: int, key: jax.Array) -> jax.Array:
    """`best` (..., N) int32 actions, each replaced with probability eps by a uniform random one."""
    import jax.numpy as jnp

    k_explore, k_action = jax.random.split(key)
    explore = jax.random.uniform(k_explore, best.shape) < eps
    rand = jax.random.randint(k_action, best.shape, 0, num_actions, jnp.int32)
    return jnp.where(explore, rand, best)


def observation(es) -> Observation:
    """What a learner sees of an env state (`brax.envs.base.State` of `CommqNavEnv`)."""
    return Observation(features=es.obs, state=es.info["world"].state_index)
