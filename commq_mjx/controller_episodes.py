"""The control layer alone, under the scripted goal-seeking policy (no learner), as
`python -m eval.controller` measures it.

The policy is the registered learner `scripted` (`commq_mjx.agents.scripted`): every robot
turns toward its goal at full speed; its commands then pass through the configured control
layer. The episodes are the evaluation's own (`commq_mjx.evaluation`: the same rollout and
summary as for a trained learner), on `episodes` random layouts. This is how docs/CONTROL.md
measures liveness and safety of the controller itself, and how the time-limit factor c of
`scenario.time_limit_factor` was chosen: `measure(..., factors)` runs the episodes once with the
longest limit asked for and reports, for each c, the share of (episode, community) pairs whose
every member arrives within ceil(c * longest travel / (max_speed * decision_dt)) decisions.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from commq_mjx import evaluation, layout
from commq_mjx import metrics as M
from commq_mjx.config import RunConfig


def controller_run(run: RunConfig) -> RunConfig:
    """`run` with the scripted policy as its learner (the world and control layer kept)."""
    return run.replace(**{"learner.name": "scripted"})


def success_within(arrival_step, labels, num_communities: int, limit: int) -> float:
    """Share of (episode, community) pairs whose every member arrived within `limit` decisions
    (arrival_step (E, N), -1 = never)."""
    arrived = (np.asarray(arrival_step) >= 0) & (np.asarray(arrival_step) <= limit)
    return float(M.community_success(arrived, np.asarray(labels), num_communities).mean())


def measure(run: RunConfig, episodes: int, seed: int, factors: tuple[float, ...] = ()) -> dict:
    """The evaluation's metrics of `episodes` scripted episodes on the layouts of `seed`, and the
    success within each time-limit factor of `factors`."""
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes={episodes!r} is invalid: allowed an integer >= 1")
    if any(not (isinstance(c, (int, float)) and c > 0) for c in factors):
        raise ValueError(f"factors={factors!r} is invalid: allowed numbers > 0")
    run = controller_run(run)
    scen = run.scenario
    travel = layout.longest_travel(scen)
    limits = {c: int(math.ceil(c * travel / (scen.max_speed * scen.decision_dt) - 1e-9)) for c in factors}
    if limits:  # one rollout long enough for every factor asked for
        run = run.replace(**{"scenario.episode_steps": max(max(limits.values()), layout.episode_limit(scen))})
    env, agent = training.build(run)
    rollout = evaluation.make_rollout(env, agent, episodes, trajectories=False)
    states = jax.tree.map(lambda x: x[None], agent.init(jax.random.PRNGKey(0)))
    _, traj, final = rollout(states, jax.random.PRNGKey(seed))
    one = lambda tree: jax.tree.map(lambda x: x[0], tree)
    res = {"num_robots": env.num_robots, "num_communities": scen.num_communities, "scenario": scen.name,
           "episodes": episodes, "longest_travel_m": travel, "control": dataclasses.asdict(env.control),
           **evaluation.summarize(env, one(traj), one(final))}
    labels = final["task_labels"][0, 0]
    res["success_by_factor"] = {f"{c:g}": {"episode_steps": n, "success_rate": success_within(
        final["arrival_step"][0], labels, scen.num_communities, n)} for c, n in limits.items()}
    return res
