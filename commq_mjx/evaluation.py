"""Greedy evaluation episodes, batched over seeds: the rollout (jitted) and its summary (host).

The same layouts (drawn from one key) are given to every seed, so seeds and learners are
compared on the same worlds. Used by `eval/` (with trajectories, for figures) and by training
(periodic greedy evaluations on held-out layouts, summaries only). What a rollout keeps and what a
summary holds is the metric table, `commq_mjx.metrics.METRICS` (formulas in docs/METRICS.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import metrics as M
from commq_mjx.agents.base import observation
from commq_mjx.devices import to_host


def make_rollout(env, agent, episodes: int, trajectories: bool = True):
    """A jitted (agent_states (S, ...), key[, variants (S,)]) -> (first, traj, final): `episodes`
    greedy episodes per seed (lane) on the layouts drawn from `key`, each lane in its arm's
    variant (`training.lane_variants`; default: the env's own); traj holds the per-step metrics the table reads
    (S, T, E) and, with `trajectories`, positions and headings (S, T, E, N, ...); final the world
    fields it reads at the episodes' end (S, E, ...). Its `compile(agent_states, key)` compiles
    the program ahead of the first call (a command times it apart from the episodes)."""
    steps = env.episode_steps
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)
    final_keys = M.final_reads()

    def one_seed(agent_state, key, variant):
        s0 = vreset(jax.random.split(key, episodes), jax.tree.map(lambda x: jnp.broadcast_to(x, (episodes,)), variant))

        def body(s, _):
            a = agent.act(agent_state, observation(s), key, True)
            n = vstep(s, a)
            w = n.info["world"]
            out = {"metrics": {k: n.metrics[k] for k in M.step_reads(n.metrics)}, "reward": n.reward,
                   "running": s.done == 0}  # the step belongs to the episode (it had not ended before)
            if trajectories:
                out.update(pos=w.pos, heading=w.heading)
            return n, out

        sT, traj = jax.lax.scan(body, s0, None, length=steps)
        w0, wT = s0.info["world"], sT.info["world"]
        first = {"pos": w0.pos, "heading": w0.heading}
        return first, traj, {k: getattr(wT, k) for k in final_keys}

    run = jax.jit(jax.vmap(one_seed, in_axes=(0, None, 0)))
    compiled = []

    def lanes(agent_states, variants):
        if variants is None:
            s = jax.tree.leaves(agent_states)[0].shape[0]
            variants = jax.tree.map(lambda x: jnp.broadcast_to(x, (s,)), env.spec.default_variant())
        return variants

    def rollout(agent_states, key, variants=None):
        return to_host((compiled[0] if compiled else run)(agent_states, key, lanes(agent_states, variants)))

    def compile_ahead(agent_states, key, variants=None) -> None:
        compiled[:] = [run.lower(agent_states, key, lanes(agent_states, variants)).compile()]

    rollout.compile = compile_ahead
    return rollout


def summarize(env, traj: dict, final: dict) -> dict:
    """The evaluation metrics of one seed's episodes (traj (T, E, ...), final (E, ...)): every
    episode metric of the table, by name."""
    return M.reduce_episodes(M.Episodes.of(env.scenario, traj, final))


def summarize_seeds(env, traj: dict, final: dict) -> list[dict]:
    """`summarize` for each seed of a seed-batched rollout."""
    s = traj["running"].shape[0]
    return [summarize(env, *jax.tree.map(lambda x, k=k: x[k], (traj, final))) for k in range(s)]


def mean_over_seeds(per_seed: list[dict]) -> dict:
    """Each metric's mean over seeds (None where no seed has a value)."""
    out = {}
    for k in per_seed[0]:
        vals = [r[k] for r in per_seed if r[k] is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out
