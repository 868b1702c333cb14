"""The batched training loop: one jitted `lax.scan` per chunk (rollout + update), a thin Python
outer loop for logging and checkpoints (see `train/train.py`).

Worlds are sharded over `jax.devices()` along the batch axis with `jax.sharding`; learner state
is replicated. One device and several run the same code.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from commq_mjx.env import CommqNavEnv


class Transition(NamedTuple):
    """One batched step of experience, every field (B, N, ...)."""

    obs: jax.Array
    s: jax.Array  # tabular state index
    a: jax.Array
    r: jax.Array
    next_obs: jax.Array
    next_s: jax.Array
    terminal: jax.Array  # reached the goal in this step: no bootstrap
    mask: jax.Array  # the robot was still active (had not arrived before this step)


class Agent(NamedTuple):
    """A learner as pure functions (configs closed over, so they are static under jit)."""

    name: str
    init: Callable[[jax.Array], Any]
    act: Callable[..., jax.Array]  # (agent_state, env_state, key, greedy) -> (B, N) int32
    update: Callable[[Any, Transition], tuple[Any, dict]]
    epsilon: Callable[[Any], jax.Array]


@struct.dataclass
class Carry:
    agent: Any
    env: Any  # batched brax State
    key: jax.Array
    ep_return: jax.Array  # (B,) running return of the current episode (world reward = robot mean)
    ep_len: jax.Array  # (B,)
    env_steps: jax.Array  # scalar int32: batched env steps taken


def _tree_where(mask: jax.Array, new, old):
    def f(n, o):
        return jnp.where(mask.reshape(mask.shape + (1,) * (o.ndim - mask.ndim)), n, o)
    return jax.tree.map(f, new, old)


def make_chunk(env: CommqNavEnv, agent: Agent, num_worlds: int, chunk_len: int) -> Callable[[Carry], tuple[Carry, dict]]:
    """(carry) -> (carry, metrics): `chunk_len` steps of act, env.step, update, fresh resets."""
    vstep = jax.vmap(env.step)
    vreset = jax.vmap(env.reset)

    def one_step(c: Carry, _):
        key, k_act, k_reset = jax.random.split(c.key, 3)
        es = c.env
        a = agent.act(c.agent, es, k_act, False)
        nxt = vstep(es, a)
        active = ~es.info["arrived"]
        tr = Transition(
            obs=es.obs, s=es.info["state_index"], a=a, r=nxt.info["robot_reward"],
            next_obs=nxt.obs, next_s=nxt.info["state_index"],
            terminal=nxt.info["arrived"] & active, mask=active,
        )
        agent_state, m = agent.update(c.agent, tr)
        ret = c.ep_return + nxt.reward
        length = c.ep_len + 1
        done = nxt.done > 0
        fdone = done.astype(jnp.float32)
        success = jnp.all(nxt.info["arrived"], axis=-1) & done
        # Only pay for a reset when some world finished (a real branch: the predicate is global).
        es_next = jax.lax.cond(
            jnp.any(done),
            lambda: _tree_where(done, vreset(jax.random.split(k_reset, num_worlds)), nxt),
            lambda: nxt,
        )
        step_m = {k: jnp.mean(v) for k, v in nxt.metrics.items()}
        step_m.update(m)
        step_m["train/mean_reward"] = jnp.mean(nxt.reward)
        step_m["train/episodes"] = jnp.sum(fdone)
        step_m["train/return_sum"] = jnp.sum(ret * fdone)
        step_m["train/success_sum"] = jnp.sum(success.astype(jnp.float32))
        step_m["train/length_sum"] = jnp.sum(length * fdone)
        c = Carry(agent=agent_state, env=es_next, key=key, ep_return=jnp.where(done, 0.0, ret),
                  ep_len=jnp.where(done, 0, length), env_steps=c.env_steps + 1)
        return c, step_m

    def chunk(c: Carry):
        c, ms = jax.lax.scan(one_step, c, None, length=chunk_len)
        sums = ("train/episodes", "train/return_sum", "train/success_sum", "train/length_sum")
        out = {k: (jnp.sum(v) if k in sums else jnp.mean(v)) for k, v in ms.items()}
        eps = jnp.maximum(out["train/episodes"], 1.0)
        out["train/episode_return"] = jnp.where(out["train/episodes"] > 0, out["train/return_sum"] / eps, jnp.nan)
        out["train/success_rate"] = jnp.where(out["train/episodes"] > 0, out["train/success_sum"] / eps, jnp.nan)
        out["train/episode_length"] = jnp.where(out["train/episodes"] > 0, out["train/length_sum"] / eps, jnp.nan)
        out["train/epsilon"] = agent.epsilon(c.agent)
        return c, out

    return chunk


def world_mesh(num_worlds: int, devices=None) -> Mesh:
    devices = list(devices or jax.devices())
    if num_worlds % len(devices):
        raise ValueError(f"num_worlds={num_worlds} is invalid: allowed a multiple of the "
                         f"{len(devices)} devices in use")
    return Mesh(devices, ("worlds",))


def shard_carry(carry: Carry, mesh: Mesh) -> Carry:
    """Worlds (leading axis of env state and episode counters) split over the mesh; the rest replicated."""
    rep = NamedSharding(mesh, P())
    bat = NamedSharding(mesh, P("worlds"))
    put = lambda tree, s: jax.tree.map(lambda x: jax.device_put(x, s), tree)
    return carry.replace(agent=put(carry.agent, rep), env=put(carry.env, bat), key=put(carry.key, rep),
                         ep_return=put(carry.ep_return, bat), ep_len=put(carry.ep_len, bat),
                         env_steps=put(carry.env_steps, rep))


def init_carry(env: CommqNavEnv, agent: Agent, num_worlds: int, key: jax.Array) -> Carry:
    k_agent, k_env, k_loop = jax.random.split(key, 3)
    es = jax.jit(jax.vmap(env.reset))(jax.random.split(k_env, num_worlds))
    return Carry(agent=agent.init(k_agent), env=es, key=k_loop, ep_return=jnp.zeros((num_worlds,)),
                 ep_len=jnp.zeros((num_worlds,), jnp.int32), env_steps=jnp.zeros((), jnp.int32))


# The physics state a step needs; everything else in mjx.Data is recomputed from it by mjx.step.
_DATA_KEEP = ("time", "qpos", "qvel", "qacc_warmstart", "ctrl")  # act is empty: no activations


def pack(carry: Carry) -> dict:
    """The carry as a checkpointable pytree, with mjx.Data cut to the fields a step reads."""
    es = carry.env
    data = {k: getattr(es.pipeline_state, k) for k in _DATA_KEEP}
    env = {"obs": es.obs, "reward": es.reward, "done": es.done, "metrics": es.metrics, "info": es.info,
           "data": data}
    return {"agent": carry.agent, "env": env, "key": carry.key, "ep_return": carry.ep_return,
            "ep_len": carry.ep_len, "env_steps": carry.env_steps}


def unpack(packed: dict, template: Carry) -> Carry:
    """Inverse of `pack`, rebuilding mjx.Data from the template's batched data."""
    e = packed["env"]
    data = template.env.pipeline_state.replace(**e["data"])
    es = template.env.replace(pipeline_state=data, obs=e["obs"], reward=e["reward"], done=e["done"],
                              metrics=e["metrics"], info=e["info"])
    return Carry(agent=packed["agent"], env=es, key=packed["key"], ep_return=packed["ep_return"],
                 ep_len=packed["ep_len"], env_steps=packed["env_steps"])


def to_host(tree):
    return jax.tree.map(lambda x: jax.device_get(x), tree)


def config_dict(cfg) -> dict:
    """A dataclass config as JSON-able dict (obstacles and tuples included)."""
    return json_safe(dataclasses.asdict(cfg))


def json_safe(x):
    """Tuples as lists, the way JSON stores them, so stored and live configs compare equal."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x
