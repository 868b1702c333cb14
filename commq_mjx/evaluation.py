"""Greedy evaluation episodes, batched over seeds: the rollout (jitted) and its summary (host).

The same layouts (drawn from one key) are given to every seed, so seeds and learners are
compared on the same worlds. Used by `eval/` (with trajectories, for figures) and by training
(periodic greedy evaluations on held-out layouts, summaries only). Each metric is defined in
`commq_mjx.metrics` and docs/METRICS.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import metrics as M
from commq_mjx.env import FILTER_METRICS
from commq_mjx.agents.base import observation

# Per-step metrics an evaluation reads (a rollout keeps only these, per step and episode).
STEP_KEYS = ("env/formation_error", "env/conflicts", "env/conflict_onsets", "env/collisions",
             "env/collisions_within", "env/collisions_between", "env/collision_onsets",
             "env/collision_onsets_within", "env/collision_onsets_between", "env/obstacle_contacts",
             "env/wall_contacts", "env/min_separation", "env/messages_community", "env/messages_all_neighbours",
             "env/messages_all_to_all", "env/nonfinite_commands", "reward/individual")
FILTER_KEYS = tuple(FILTER_METRICS)  # with the filter on
FINAL_KEYS = ("arrived", "arrival_step", "path_length", "start_pos", "goal", "task_labels")


def make_rollout(env, agent, episodes: int, trajectories: bool = True):
    """A jitted (agent_states (S, ...), key) -> (first, traj, final): `episodes` greedy episodes
    per seed on the layouts drawn from `key`; traj holds per-step metrics (S, T, E) and, with
    `trajectories`, positions and headings (S, T, E, N, ...)."""
    steps = env.episode_steps
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)
    keys = STEP_KEYS + (FILTER_KEYS if env.control.safety_filter else ())

    def one_seed(agent_state, key):
        s0 = vreset(jax.random.split(key, episodes))

        def body(s, _):
            a = agent.act(agent_state, observation(s), key, True)
            n = vstep(s, a)
            w = n.info["world"]
            out = {"metrics": {k: n.metrics[k] for k in keys}, "reward": n.reward,
                   "running": s.done == 0}  # the step belongs to the episode (it had not ended before)
            if trajectories:
                out.update(pos=w.pos, heading=w.heading)
            return n, out

        sT, traj = jax.lax.scan(body, s0, None, length=steps)
        w0, wT = s0.info["world"], sT.info["world"]
        first = {"pos": w0.pos, "heading": w0.heading}
        return first, traj, {k: getattr(wT, k) for k in FINAL_KEYS}

    run = jax.jit(jax.vmap(one_seed, in_axes=(0, None)))
    from commq_mjx.devices import to_host

    return lambda agent_states, key: to_host(run(agent_states, key))


def summarize(env, traj: dict, final: dict) -> dict:
    """The evaluation metrics of one seed's episodes (traj (T, E, ...), final (E, ...))."""
    cfg = env.scenario
    labels = final["task_labels"][0]
    run = traj["running"].astype(float)  # (T, E)
    m = traj["metrics"]
    e = run.shape[1]
    robot_steps = run.sum() * cfg.num_robots
    wsum = lambda k: float((m[k] * run).sum())
    arrived = np.asarray(final["arrived"], bool)
    succ = M.community_success(arrived, labels, cfg.num_communities)
    ctime = M.completion_times(final["arrival_step"], labels, cfg.num_communities, cfg.decision_dt)
    eff = M.path_efficiency(final["start_pos"], final["goal"], final["path_length"], arrived, cfg.goal_radius)
    min_sep = np.where(run > 0, m["env/min_separation"], np.inf).min(axis=0)  # (E,)
    nanmean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else None
    t_arrive = np.where(np.asarray(final["arrival_step"]) >= 0, final["arrival_step"], np.nan) * cfg.decision_dt
    extra = {}
    if "env/filter_interventions" in m:
        extra = {"filter_interventions_per_robot_step": wsum("env/filter_interventions") / robot_steps,
                 "filter_speed_cut_per_robot_step": wsum("env/filter_speed_cut") / robot_steps,
                 "filter_waiting_per_robot_step": wsum("env/filter_waiting") / robot_steps}
    return {
        "success_rate": float(succ.mean()),
        "robot_arrival_rate": float(arrived.mean()),
        "completion_time": nanmean(np.where(succ, ctime, np.nan)),
        "path_length": float(np.mean(final["path_length"])),
        "path_efficiency": float(np.mean(np.where(arrived, np.nan_to_num(eff), 0.0))),
        "path_efficiency_arrived": nanmean(eff),
        "formation_error": wsum("env/formation_error") / run.sum(),
        "collision_events": wsum("env/collision_onsets") / e,
        "collision_events_within": wsum("env/collision_onsets_within") / e,
        "collision_events_between": wsum("env/collision_onsets_between") / e,
        "collision_pair_steps": wsum("env/collisions") / e,
        "collision_pair_steps_within": wsum("env/collisions_within") / e,
        "collision_pair_steps_between": wsum("env/collisions_between") / e,
        "conflict_events": wsum("env/conflict_onsets") / e,
        "conflict_rate": 1000.0 * wsum("env/conflict_onsets") / robot_steps,
        "conflict_steps_per_1000": 1000.0 * wsum("env/conflicts") / robot_steps,
        "obstacle_contacts": (wsum("env/obstacle_contacts") + wsum("env/wall_contacts")) / e,
        "min_separation": float(min_sep.mean()),
        "min_separation_overall": float(min_sep.min()),
        "episode_return": float((traj["reward"] * run).sum() / e),
        # r_ind alone: the part of the reward both methods optimise, so it compares them fairly
        "individual_return": wsum("reward/individual") / e,
        "messages_per_step": wsum("env/messages_community") / run.sum(),
        "messages_per_step_all_neighbours": wsum("env/messages_all_neighbours") / run.sum(),
        "messages_per_step_all_to_all": wsum("env/messages_all_to_all") / run.sum(),
        "nonfinite_commands": wsum("env/nonfinite_commands") / e,
        "mean_episode_steps": float(run.sum(axis=0).mean()),
        "episode_limit": int(run.shape[0]),
        "mean_arrival_time_s": nanmean(t_arrive),
        "last_arrival_time_s": float(np.nanmax(t_arrive)) if np.isfinite(t_arrive).any() else None,
        **extra,
    }


def summarize_seeds(env, traj: dict, final: dict) -> list[dict]:
    """`summarize` for each seed of a seed-batched rollout."""
    s = traj["running"].shape[0]
    return [summarize(env, jax.tree.map(lambda x: x[k], traj), jax.tree.map(lambda x: x[k], final))
            for k in range(s)]


def mean_over_seeds(per_seed: list[dict]) -> dict:
    """Each metric's mean over seeds (None where no seed has a value)."""
    out = {}
    for k in per_seed[0]:
        vals = [r[k] for r in per_seed if r[k] is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out
