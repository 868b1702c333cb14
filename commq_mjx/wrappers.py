"""Wrappers for the Brax API.

Brax's `AutoResetWrapper` returns every finished world to the cached first state of that world,
so a training run would replay the same initial layouts forever. `FreshAutoResetWrapper` draws a
new random initial state at each reset instead (MuJoCo Playground's `full_reset=True` idea).
"""

from __future__ import annotations

import commq_mjx._mjx  # noqa: F401  (first: quiets MJX's import)

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

# Keys Brax's EpisodeWrapper owns; they carry over a reset unchanged (it resets them itself).
_EPISODE_KEYS = ("steps", "truncation", "episode_done", "episode_metrics")
RESET_KEY = "reset_rng"


def _where(done, new, old):
    d = jnp.reshape(done, done.shape + (1,) * (old.ndim - done.ndim))
    return jnp.where(d, new, old)


class FreshAutoResetWrapper(Wrapper):
    """Resets a finished world to a freshly drawn random initial state.

    Works batched (outside `VmapWrapper`) or per world; keys are split per world, so every world
    and every reset gets its own draw.
    """

    def reset(self, rng: jax.Array) -> State:
        k_env, k_next = jax.random.split(rng) if rng.ndim == 1 else jax.vmap(jax.random.split)(rng).swapaxes(0, 1)
        state = self.env.reset(k_env)
        state.info[RESET_KEY] = k_next
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = state.info[RESET_KEY]
        if keys.ndim == 1:
            k_next, k_reset = jax.random.split(keys)
        else:
            k_next, k_reset = jax.vmap(jax.random.split)(keys).swapaxes(0, 1)
        fresh = self.env.reset(k_reset)
        done = state.done > 0
        pipeline_state = jax.tree.map(lambda n, o: _where(done, n, o), fresh.pipeline_state, state.pipeline_state)
        obs = _where(done, fresh.obs, state.obs)
        info = dict(state.info)
        for k, v in fresh.info.items():
            if k not in _EPISODE_KEYS and k != RESET_KEY:
                info[k] = jax.tree.map(lambda n, o: _where(done, n, o), v, state.info[k])
        info[RESET_KEY] = k_next
        return state.replace(pipeline_state=pipeline_state, obs=obs, info=info)
