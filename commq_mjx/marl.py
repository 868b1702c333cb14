"""A JaxMARL-style multi-agent view of `commq_nav`: one agent per robot.

JaxMARL's environments are single-world `MultiAgentEnv`s whose observations, rewards and dones
are dictionaries keyed by agent name, with `dones["__all__"]` the end of the episode, and whose
`step(key, state, actions)` resets a finished world itself. `CommqNavMARL` is one of them (a
subclass of JaxMARL's base class, so its `step`, the auto-reset, is JaxMARL's own), over the same
world as the Brax env: code written against that contract runs on it unchanged (the test suite
runs JaxMARL's `LogWrapper` and its IPPO baseline's batching over vmapped worlds on it). Needs
the `marl` extra (`pip install 'commq_mjx[marl]'`, which installs `jaxmarl`).

    from commq_mjx.marl import CommqNavMARL
    env = CommqNavMARL(num_robots=30, num_communities=3)   # the Brax env's keywords, or env=CommqNavEnv(...)
    obs, state = env.reset(key)                              # obs["agent_0"]: (D,) robot 0's s_i
    actions = {a: env.action_space(a).sample(k) for a, k in zip(env.agents, jax.random.split(key, env.num_agents))}
    obs, state, rewards, dones, infos = env.step(key, state, actions)

What each dictionary holds (agent `agent_i` is robot i):

- `obs[a]`: the robot's observation, (D,) float32 (`CommqNavEnv`'s `state.obs[i]`: s_i = [x_i,
  x̄_c(i)] with the community state, x_i without);
- `rewards[a]`: its reward r_ind + lambda r_com (`World.robot_reward[i]`; 0 once it has parked);
- `dones[a]`: it has reached its goal (it parks; its actions are ignored and its reward is 0
  from then on), or the episode has ended; `dones["__all__"]`: the episode has ended (every robot
  arrived, or the time limit);
- `infos`: per-agent arrays of shape (num_agents,), as JaxMARL's baselines reshape them:
  `arrived` and `truncated` (the time limit ended the episode before the robot arrived: a learner
  that bootstraps at the time limit reads it). The world's own metrics stay in the state
  (`state.metrics`, `state.info["world"]`).

The state is the Brax env's `State`. Action spaces are `Discrete(15)` (the indices of
`commq_mjx.control.action_table`) or, with `action_type="continuous"`, `Box` (v, omega) within
[0, max_speed] x [-max_turn_rate, max_turn_rate]; observation spaces `Box(-inf, inf, (D,))`, as
JaxMARL's MPE declares them. Every action is available (`get_avail_actions`), and
`agent_classes` groups the robots by task community. Worlds batch with `jax.vmap`.
"""

from __future__ import annotations

import contextlib
import io
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp

from commq_mjx import control
from commq_mjx.env import CommqNavEnv

try:
    with contextlib.redirect_stdout(io.StringIO()):  # jaxmarl prints a line about its submodules on import
        from jaxmarl.environments.multi_agent_env import MultiAgentEnv
        from jaxmarl.environments.spaces import Box, Discrete
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError("commq_mjx.marl needs jaxmarl: pip install 'commq_mjx[marl]'") from e

ACTION_TYPES = ("discrete", "continuous")


class CommqNavMARL(MultiAgentEnv):
    """`commq_nav` as a JaxMARL `MultiAgentEnv`, one agent per robot (module docstring)."""

    def __init__(self, env: CommqNavEnv | None = None, action_type: Literal["discrete", "continuous"] = "discrete",
                 **env_kwargs):
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type={action_type!r} is invalid: allowed one of {ACTION_TYPES}")
        if env is not None and env_kwargs:
            raise ValueError(f"{sorted(env_kwargs)} is invalid beside env=: allowed the env or its keywords, not both")
        self.env = env if env is not None else CommqNavEnv(**env_kwargs)
        super().__init__(num_agents=self.env.num_robots)  # agents agent_0 ... agent_{N-1}
        self.action_type = action_type
        sc = self.env.scenario
        obs_space = Box(-jnp.inf, jnp.inf, (self.env.observation_size,), jnp.float32)
        if action_type == "discrete":
            act_space = Discrete(control.NUM_ACTIONS)
        else:
            act_space = Box(jnp.array([0.0, -sc.max_turn_rate]), jnp.array([sc.max_speed, sc.max_turn_rate]), (2,),
                            jnp.float32)
        self.observation_spaces = {a: obs_space for a in self.agents}
        self.action_spaces = {a: act_space for a in self.agents}

    @property
    def agent_classes(self) -> dict:
        """{"community_k": the agents of task community k}."""
        labels = self.env.scenario.assigned_labels
        return {f"community_{k}": [a for a, c in zip(self.agents, labels) if c == k]
                for k in range(self.env.scenario.num_communities)}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array):
        state = self.env.reset(key)
        return self.get_obs(state), state

    def step_env(self, key: jax.Array, state, actions: dict):
        """One decision of every robot, without the auto-reset (`step` adds it). The env draws
        its own randomness from the state, so `key` is unused."""
        state = self.env.step(state, self._stacked(actions))
        w = state.info["world"]
        done = state.done > 0
        dones = {a: w.arrived[i] | done for i, a in enumerate(self.agents)}
        dones["__all__"] = done
        rewards = {a: w.robot_reward[i] for i, a in enumerate(self.agents)}
        infos = {"arrived": w.arrived, "truncated": w.time_up & ~w.arrived}
        return self.get_obs(state), state, rewards, dones, infos

    def get_obs(self, state) -> dict:
        return {a: state.obs[i] for i, a in enumerate(self.agents)}

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state) -> dict:
        n = control.NUM_ACTIONS if self.action_type == "discrete" else 1
        return {a: jnp.ones((n,), bool) for a in self.agents}

    def _stacked(self, actions: dict) -> jax.Array:
        """The env's action array from the per-agent dictionary: int32 (N,) or float (N, 2)."""
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions lack {missing[:3]}{'...' if len(missing) > 3 else ''}: allowed a dict with "
                             f"one action per agent of env.agents")
        a = jnp.stack([jnp.asarray(actions[a]) for a in self.agents])
        return a.astype(jnp.int32) if self.action_type == "discrete" else a.astype(jnp.float32)
