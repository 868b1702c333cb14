"""A scripted reference policy registered as a learner that does not learn: `scripted`.

Every robot turns toward its goal (omega = 2 x bearing error, clipped) at full speed, slowing
(to half its distance to the goal, per second, at least 0.2 max_speed) when the goal is off
to the side and close, so that it does not orbit the goal. It reads only the first three
observation features (goal distance / arena size, goal bearing cosine and sine), which both
states share, and returns (v, omega) commands; the control layer (formation term, safety
filter, priority, exchange) then applies to them exactly as to a learner's. The `controller`
arm of a comparison is this policy under the full control layer: the obvious policy a learner
has to beat.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from commq_mjx.agents.base import Agent, EnvShape, LearnerConfig, LearnerSpec, rollout_steps

HEADING_GAIN = 2.0  # rad/s per rad of bearing error
ALIGNED = 0.5  # rad: bearing error below which the robot drives at full speed


@struct.dataclass
class ScriptedState:
    step: jax.Array  # env steps seen (int32), so a checkpoint records how far the run went


def goal_seeking(features: jax.Array, shape: EnvShape) -> jax.Array:
    """(..., N, 2) (v, omega) commands from observations (..., N, D)."""
    dist = features[..., 0] * shape.arena_size
    err = jnp.arctan2(features[..., 2], features[..., 1])
    slow = jnp.clip(0.5 * dist, 0.2 * shape.max_speed, shape.max_speed)
    v = jnp.where(jnp.abs(err) < ALIGNED, shape.max_speed, slow)
    omega = jnp.clip(HEADING_GAIN * err, -shape.max_turn_rate, shape.max_turn_rate)
    return jnp.stack([v, omega], -1)


def make(cfg: LearnerConfig, shape: EnvShape) -> Agent:
    """The goal-seeking policy (no parameters, nothing learned)."""
    return Agent(
        name="scripted",
        describe="scripted goal-seeking policy (turn toward the goal at full speed; nothing learned)",
        init=lambda key: ScriptedState(step=jnp.zeros((), jnp.int32)),
        act=lambda st, obs, key, greedy: goal_seeking(obs.features, shape),
        update=lambda st, tr: (st.replace(step=st.step + rollout_steps(tr)), {}),
        epsilon=lambda st: jnp.zeros(()),
        learns=False,
        exploration="none (a fixed policy)",
    )


SPEC = LearnerSpec(name="scripted", make=make, aliases={"controller": "community"}, learns=False,
                   arms={"controller": {}}, describe="the scripted goal-seeking reference policy (learns nothing)")
