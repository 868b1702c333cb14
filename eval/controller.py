"""The control layer alone, under the scripted goal-seeking policy (no learner):
`python -m eval.controller [--num-robots 40 --num-communities 5] [--episodes 64] [--factors 2 2.5 3]`.

The policy is the registered learner `scripted` (`commq_mjx.agents.scripted`): every robot
turns toward its goal at full speed; its commands then pass through the configured control
layer. The episodes are the evaluation's own (`commq_mjx.evaluation`: the same rollout and
summary as for a trained learner), on `episodes` random layouts. This is how docs/CONTROL.md
measures liveness and safety of the controller itself, and how the time-limit factor c of
`scenario.time_limit_factor` was chosen: `--factors` runs the episodes once with the longest
limit asked for and reports, for each c, the share of (episode, community) pairs whose every
member arrives within ceil(c * longest travel / (max_speed * decision_dt)) decisions.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from typing import Annotated, Optional

import jax
import numpy as np
import tyro

from commq_mjx import cli, evaluation, layout
from commq_mjx import metrics as M
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.config import RunConfig, validate


@dataclasses.dataclass(frozen=True)
class ControllerArgs:
    """Measure the control layer under the scripted goal-seeking policy."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    episodes: int = 16
    """Random layouts (episodes) run in parallel."""
    layout_seed: int = 12345
    """Seed of the layouts."""
    factors: tuple[float, ...] = ()
    """Time-limit factors c to report success for (one rollout at the largest; empty: the run's
    own time limit only)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def controller_run(run: RunConfig) -> RunConfig:
    """`run` with the scripted policy as its learner (the world and control layer kept)."""
    return run.replace(**{"learner.name": "scripted"})


def success_within(arrival_step, labels, num_communities: int, limit: int) -> float:
    """Share of (episode, community) pairs whose every member arrived within `limit` decisions
    (arrival_step (E, N), -1 = never)."""
    arrived = (np.asarray(arrival_step) >= 0) & (np.asarray(arrival_step) <= limit)
    return float(M.community_success(arrived, np.asarray(labels), num_communities).mean())


def measure(run: RunConfig, episodes: int, seed: int, factors: tuple[float, ...] = ()) -> dict:
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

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


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = cli.parse(ControllerArgs, argv)
    if not isinstance(args.episodes, int) or args.episodes < 1:
        raise ValueError(f"episodes={args.episodes!r} is invalid: allowed an integer >= 1")
    if any(not (isinstance(c, (int, float)) and c > 0) for c in args.factors):
        raise ValueError(f"factors={args.factors!r} is invalid: allowed numbers > 0")
    res = measure(validate(args.run), args.episodes, args.layout_seed, tuple(args.factors))
    text = json.dumps(res, indent=1)
    if args.out:
        write_text_atomic(args.out, text + "\n")
        print(f"wrote {args.out}", file=sys.stderr)
    print(text)
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
