"""Decisions to unicycle commands, and commands to actuator targets.

The discrete action set is speed level x turn level (section 4's "direction selection, speed
level adjustment"):

  index a = 5 * speed_level + turn_level,  speed_level in {0, 1, 2}, turn_level in {0..4}
  v     = SPEED_LEVELS[speed_level] * max_speed      SPEED_LEVELS = (0, 0.5, 1)
  omega = TURN_LEVELS[turn_level] * max_turn_rate    TURN_LEVELS  = (-1, -0.5, 0, 0.5, 1)

so action 2 (v = 0, omega = 0) is stop, actions 0-4 turn on the spot, 12 is full speed straight
ahead and 10 / 14 are full speed hard right / hard left.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

SPEED_LEVELS = (0.0, 0.5, 1.0)
TURN_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
NUM_ACTIONS = len(SPEED_LEVELS) * len(TURN_LEVELS)
STOP_ACTION = TURN_LEVELS.index(0.0)


def action_table(max_speed: float, max_turn_rate: float) -> jax.Array:
    """(NUM_ACTIONS, 2) array of (v, omega) for each discrete action."""
    v = jnp.repeat(jnp.asarray(SPEED_LEVELS), len(TURN_LEVELS)) * max_speed
    w = jnp.tile(jnp.asarray(TURN_LEVELS), len(SPEED_LEVELS)) * max_turn_rate
    return jnp.stack([v, w], -1)


def to_command(actions: jax.Array, max_speed: float, max_turn_rate: float) -> jax.Array:
    """int (N,) action indices or float (N, 2) (v, omega) -> clipped (N, 2) (v, omega).

    Reverse motion is not part of the model: v is clipped to [0, max_speed].
    """
    if jnp.issubdtype(actions.dtype, jnp.integer):
        return action_table(max_speed, max_turn_rate)[jnp.clip(actions, 0, NUM_ACTIONS - 1)]
    v = jnp.clip(actions[..., 0], 0.0, max_speed)
    w = jnp.clip(actions[..., 1], -max_turn_rate, max_turn_rate)
    return jnp.stack([v, w], -1)


def chord_heading(heading: jax.Array, omega: jax.Array, dt: float) -> jax.Array:
    """Direction of the chord of a unicycle arc held for dt: the exact mean heading."""
    return heading + 0.5 * omega * dt


def chord_speed(v: jax.Array, omega: jax.Array, dt: float) -> jax.Array:
    """Chord length / dt of an arc: v * sinc(omega dt / 2), so a held (v, omega) lands exactly."""
    x = 0.5 * omega * dt
    return v * jnp.sinc(x / jnp.pi)


def wall_guard(pos: jax.Array, heading: jax.Array, cmd: jax.Array, dt: float, lo: float, hi: float) -> jax.Array:
    """Zero the forward speed of robots whose next chord would leave [lo, hi]^2 (they may still turn)."""
    v, w = cmd[:, 0], cmd[:, 1]
    th = chord_heading(heading, w, dt)
    nxt = pos + (chord_speed(v, w, dt) * dt)[:, None] * jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    inside = jnp.all((nxt >= lo) & (nxt <= hi), axis=-1)
    return jnp.stack([jnp.where(inside, v, 0.0), w], -1)
