"""The batched training loop: one jitted `lax.scan` per chunk (act, env step, update, fresh
resets), over S seeds x B worlds at once; the Python outer loop for logging and checkpoints
is `commq_mjx.driver`.

Seeds are a batch axis like worlds: every array of the carry leads with (S, ...), each seed
with its own learner state, RNG and worlds, nothing shared, so seed k of an S-seed program is
the run of seed k alone. The loop is typed against the learner protocol (`agents.base`) and
reads the env only through its documented state (`World`).

Over devices, a 2-D mesh ("seeds", "worlds") splits the seeds where their count allows and the
worlds otherwise; learner states follow their seed, and a learner update that reduces over
worlds is the same reduction on every device.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import commq_mjx._mjx  # noqa: F401  (first: quiets MJX's import)

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from commq_mjx import agents
from commq_mjx.agents.base import Agent, EnvShape, Transition, observation
from commq_mjx.config import RunConfig, resolve
from commq_mjx.devices import to_host  # noqa: F401  (training.to_host: the carry to the host)
from commq_mjx.env import CommqNavEnv, env_from_run


@struct.dataclass
class Carry:
    agent: Any  # (S, ...) learner states
    env: State  # (S, B, ...) batched brax states
    key: jax.Array  # (S, 2)
    ep_return: jax.Array  # (S, B) running return of the current episode (world reward = robot mean)
    ep_len: jax.Array  # (S, B)
    env_steps: jax.Array  # () int32: batched env steps taken (the same for every seed)


def build(run: RunConfig, scenario=None, community=None, control=None) -> tuple[CommqNavEnv, Agent]:
    """The env and agent a run trains (or, with other parts, is evaluated on)."""
    run = resolve(run)
    env = env_from_run(run, scenario, community, control)
    cfg = env.scenario
    shape = EnvShape(num_robots=env.num_robots, num_actions=env.num_actions, num_states=env.num_states,
                     observation_size=env.observation_size, arena_size=cfg.arena, max_speed=cfg.max_speed,
                     max_turn_rate=cfg.max_turn_rate)
    return env, agents.make_agent(run.learner, shape)


def seed_keys(seed: int, num_seeds: int) -> jax.Array:
    """(S, 2): seed k of a run is PRNGKey(seed + k), so it equals a one-seed run with that seed."""
    return jnp.stack([jax.random.PRNGKey(seed + k) for k in range(num_seeds)])


def _tree_where(mask: jax.Array, new, old):
    def f(n, o):
        return jnp.where(mask.reshape(mask.shape + (1,) * (o.ndim - mask.ndim)), n, o)
    return jax.tree.map(f, new, old)


def per_seed(fn: Callable) -> Callable:
    """`fn` over the leading seed axis of all its arguments. On accelerators the seeds are
    vmapped (one batched computation); on the CPU they run one after another inside the program
    (lax.map), where batching gains nothing (XLA's CPU matmuls even run slower with a batch
    axis: docs/BENCHMARKS.md, "Speed notes behind the code") and each seed then computes bit for
    bit what it computes alone."""
    vfn = jax.vmap(fn)

    def call(*args):
        s = jax.tree.leaves(args)[0].shape[0]
        if s == 1:
            return jax.tree.map(lambda x: x[None], fn(*jax.tree.map(lambda x: x[0], args)))
        if jax.default_backend() == "cpu":
            return jax.lax.map(lambda a: fn(*a), args)
        return vfn(*args)

    return call


SUM_KEYS = ("train/episodes", "train/return_sum", "train/success_sum", "train/length_sum")


def make_chunk(env: CommqNavEnv, agent: Agent, num_worlds: int, chunk_len: int, *, rollout_steps: int = 1,
               reset: str = "pool", metrics: bool = True) -> Callable[[Carry], tuple[Carry, dict]]:
    """(carry) -> (carry, metrics (S,) each): `chunk_len` env steps of every world, as rollouts of
    `rollout_steps` steps (act, env.step, resets) each followed by one learner update on the
    rollout, stacked (S, B, T, N, ...). T = 1 updates after every step.

    A world whose episode ends restarts from a fresh random layout. `reset='pool'` (default)
    draws one fresh layout per world at the start of the chunk, so the reset is computed once
    per chunk rather than at every step some world finishes (with thousands of worlds, that is
    nearly every step); a world that finished twice within one chunk (an episode shorter than
    the chunk) would start its third episode from the same layout as its second. `reset='cond'`
    computes a reset of every world at each step some world finished. `metrics=False` returns
    the training metrics only (benchmarks: the env's own metric reductions switched off).

    The transition of a step that ends an episode keeps the state before the reset as its
    next observation (a truncation bootstraps from it) and says `last`, so no return runs into
    the fresh episode that follows within the rollout.
    """
    if chunk_len % rollout_steps:
        raise ValueError(f"loop.chunk={chunk_len} is invalid: allowed a multiple of rollout_steps={rollout_steps}")
    vstep = jax.vmap(jax.vmap(env.step))
    vreset = jax.vmap(jax.vmap(env.reset))  # (keys (S, B), variants (S, B)): each world keeps its arm
    if agent.explore is None:
        explore = per_seed(lambda st, obs, key: (agent.act(st, obs, key, False), {}))
    else:
        explore = per_seed(agent.explore)
    update = per_seed(agent.update)
    split = lambda keys, n: jax.vmap(lambda k: jax.random.split(k, n))(keys)

    def one_step(c: Carry, pool):
        keys = split(c.key, 3)
        key, k_act, k_reset = keys[:, 0], keys[:, 1], keys[:, 2]
        es = c.env
        w = es.info["world"]
        a, extras = explore(c.agent, observation(es), k_act)
        nxt = vstep(es, a)
        nw = nxt.info["world"]
        active = ~w.arrived
        ret = c.ep_return + nxt.reward
        length = c.ep_len + 1
        done = nxt.done > 0  # (S, B)
        tr = Transition(obs=observation(es), a=a, r=nw.robot_reward, next_obs=observation(nxt),
                        terminal=nw.arrived & active, mask=active,
                        last=jnp.broadcast_to(done[..., None], active.shape), extras=extras)
        fdone = done.astype(jnp.float32)
        success = jnp.all(nw.arrived, axis=-1) & done
        if pool is not None:
            es_next = _tree_where(done, pool, nxt)
        else:  # a real branch: the predicate is global, so the reset is only paid when some world finished
            es_next = jax.lax.cond(jnp.any(done), lambda: _tree_where(
                done, vreset(split(k_reset, num_worlds), es.info["variant"]), nxt), lambda: nxt)
        step_m = {k: jnp.mean(v, axis=1) for k, v in nxt.metrics.items()} if metrics else {}
        step_m["train/mean_reward"] = jnp.mean(nxt.reward, axis=1)
        step_m["train/episodes"] = jnp.sum(fdone, axis=1)
        step_m["train/return_sum"] = jnp.sum(ret * fdone, axis=1)
        step_m["train/success_sum"] = jnp.sum(success.astype(jnp.float32), axis=1)
        step_m["train/length_sum"] = jnp.sum(length * fdone, axis=1)
        c = Carry(agent=c.agent, env=es_next, key=key, ep_return=jnp.where(done, 0.0, ret),
                  ep_len=jnp.where(done, 0, length), env_steps=c.env_steps + 1)
        return c, (tr, step_m)

    def rollout(c: Carry, pool):
        c, (trs, step_m) = jax.lax.scan(lambda cc, _: one_step(cc, pool), c, None, length=rollout_steps)
        trs = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 2), trs)  # (T, S, B, N, ...) -> (S, B, T, N, ...)
        agent_state, learn_m = update(c.agent, trs)
        return c.replace(agent=agent_state), (step_m, learn_m)

    def chunk(c: Carry):
        pool = None
        if reset == "pool":
            keys = split(c.key, 2)
            c = c.replace(key=keys[:, 0])
            pool = vreset(split(keys[:, 1], num_worlds), c.env.info["variant"])
        c, (step_ms, learn_ms) = jax.lax.scan(lambda cc, _: rollout(cc, pool), c, None,
                                              length=chunk_len // rollout_steps)
        step_ms = jax.tree.map(lambda v: v.reshape((chunk_len,) + v.shape[2:]), step_ms)  # (R, T, S) -> (R T, S)
        out = {k: (jnp.sum(v, 0) if k in SUM_KEYS else jnp.mean(v, 0)) for k, v in step_ms.items()}
        out.update({k: jnp.mean(v, 0) for k, v in learn_ms.items()})
        eps = jnp.maximum(out["train/episodes"], 1.0)
        some = out["train/episodes"] > 0
        out["train/episode_return"] = jnp.where(some, out["train/return_sum"] / eps, jnp.nan)
        out["train/success_rate"] = jnp.where(some, out["train/success_sum"] / eps, jnp.nan)
        out["train/episode_length"] = jnp.where(some, out["train/length_sum"] / eps, jnp.nan)
        out["train/epsilon"] = per_seed(agent.epsilon)(c.agent)
        return c, out

    return chunk


def make_mesh(num_seeds: int, num_worlds: int, devices=None) -> Mesh:
    """A ("seeds", "worlds") mesh: the seeds split over gcd(S, D) device groups, the worlds of
    each over the rest."""
    devices = list(devices or jax.devices())
    d = len(devices)
    ds = math.gcd(num_seeds, d)
    dw = d // ds
    if num_worlds % dw:
        raise ValueError(f"num_worlds={num_worlds} is invalid: allowed a multiple of {dw} (the {d} devices "
                         f"in use, {ds} per seed group)")
    return Mesh(np.asarray(devices).reshape(ds, dw), ("seeds", "worlds"))


def shard_carry(carry: Carry, mesh: Mesh) -> Carry:
    """Seeds (and worlds) split over the mesh; the step count replicated."""
    seeds = NamedSharding(mesh, P("seeds"))
    worlds = NamedSharding(mesh, P("seeds", "worlds"))
    # From host values (the same in every process of a multi-host run: each takes its own shards).
    def put(tree, sharding):
        def one(x):
            x = np.asarray(jax.device_get(x))
            return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
        return jax.tree.map(one, tree)

    return carry.replace(agent=put(carry.agent, seeds), env=put(carry.env, worlds), key=put(carry.key, seeds),
                         ep_return=put(carry.ep_return, worlds), ep_len=put(carry.ep_len, worlds),
                         env_steps=put(carry.env_steps, NamedSharding(mesh, P())))


def compile_chunk(chunk, carry: Carry, mesh: Mesh):
    """The chunk compiled once for this carry, its carry donated and kept on the same shardings
    from call to call (so the compiled program always fits its input)."""
    shardings = jax.tree.map(lambda x: x.sharding, carry)
    metrics = NamedSharding(mesh, P())
    return jax.jit(chunk, donate_argnums=0, in_shardings=(shardings,),
                   out_shardings=(shardings, metrics)).lower(carry).compile()


def agent_template(agent: Agent, num_seeds: int):
    """Shapes and dtypes of the S seeds' learner states, as a checkpoint holds them (nothing is
    computed: what evaluation restores into)."""
    return jax.eval_shape(jax.vmap(agent.init), seed_keys(0, num_seeds))


def lane_variants(env: CommqNavEnv, num_seeds: int, variants=None):
    """(S,) variants: one per lane (`variants`, stacked), or the env's own for every lane."""
    if variants is None:
        variants = [env.spec.default_variant()] * num_seeds
    if len(variants) != num_seeds:
        raise ValueError(f"{len(variants)} variants for {num_seeds} lanes: allowed one per lane")
    return jax.tree.map(lambda *x: jnp.stack(x), *variants)


def init_carry(env: CommqNavEnv, agent: Agent, num_worlds: int, keys: jax.Array, variants=None) -> Carry:
    """The carry of S lanes from their keys (S, 2) (see `seed_keys`) and, in a fused program,
    their arms' variants (a list of S `Variant`s; default: the env's own config in every lane).
    A lane is the run of its key and variant alone: nothing is shared between lanes."""
    s = keys.shape[0]
    split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
    k_agent, k_env, k_loop = split[:, 0], split[:, 1], split[:, 2]
    env_keys = jax.vmap(lambda k: jax.random.split(k, num_worlds))(k_env)
    per_world = jax.tree.map(lambda x: jnp.repeat(x[:, None], num_worlds, 1), lane_variants(env, s, variants))
    es = jax.jit(jax.vmap(jax.vmap(env.reset)))(env_keys, per_world)
    return Carry(agent=agent_init_program(agent)(k_agent), env=es, key=k_loop, ep_return=jnp.zeros((s, num_worlds)),
                 ep_len=jnp.zeros((s, num_worlds), jnp.int32), env_steps=jnp.zeros((), jnp.int32))


def agent_init_program(agent: Agent) -> Callable:
    """The jitted start of S lanes' agents from their keys (S, 2), one lane after another
    (`lax.map`), not vmapped: a vmapped orthogonal initialisation (IPPO's) is a batched QR,
    which jaxlib's LAPACK kernels on the CPU split over XLA's intra-op pool and wait on there;
    two at once hold both threads of a 2-core machine and the run sleeps at 0 % CPU forever (as
    `_mjx.cpu_linear_algebra_without_lapack` says of Cholesky): `eval.compare --quick`'s fused
    IPPO pair (4 lanes) hung so, before its first chunk, in 2 of 6 runs on a 2-core CPU."""
    return jax.jit(lambda k: jax.lax.map(agent.init, k))


def pack(env: CommqNavEnv, carry: Carry) -> dict:
    """The carry as a checkpointable pytree; the env decides what of its state is kept."""
    return {"agent": carry.agent, "env": env.checkpoint_state(carry.env), "key": carry.key,
            "ep_return": carry.ep_return, "ep_len": carry.ep_len, "env_steps": carry.env_steps}


def unpack(env: CommqNavEnv, packed: dict, template: Carry) -> Carry:
    """Inverse of `pack`, rebuilding what the env does not keep from the template."""
    return Carry(agent=packed["agent"], env=env.restore_state(packed["env"], template.env), key=packed["key"],
                 ep_return=packed["ep_return"], ep_len=packed["ep_len"], env_steps=packed["env_steps"])


def step_count(carry: Carry) -> int:
    """The env step count, replicated on every device: read from this process's own copy (no
    collective, so it costs nothing in a multi-process run)."""
    x = carry.env_steps
    if isinstance(x, jax.Array):
        x = x.addressable_data(0)
    return int(jax.device_get(x))


