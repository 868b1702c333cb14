"""The control layer alone, under a hand-written goal-seeking policy (no learner):
`python -m eval.controller [--num-robots 40 --num-communities 5] [--episodes 16] [--control.safety-filter]`.

Every robot drives at full speed and turns toward its goal; the commands then pass through the
configured control layer (formation term, wall guard, safety filter with its deadlock breaking).
Reports, over `episodes` random layouts: the share of robots that arrive within the episode, the
share of (episode, community) pairs that all arrive, collision events and pair-steps, the
smallest separation, and the filter's interventions. This is how docs/CONTROL.md measures
liveness and safety of the controller itself.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Annotated, Optional

import tyro

from commq_mjx import cli
from commq_mjx.config import RunConfig, validate


@dataclasses.dataclass(frozen=True)
class ControllerArgs:
    """Measure the control layer under a goal-seeking policy."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    episodes: int = 16
    """Random layouts (episodes) run in parallel."""
    layout_seed: int = 12345
    """Seed of the layouts."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def goal_seeking(state):
    """(..., N, 2) commands: turn toward the goal (omega = 2 x heading error, clipped) at full
    speed, slowing down (to half the distance to the goal, per second) when the goal is closer
    than the turning circle lets the robot reach it (so that it does not orbit its goal)."""
    import jax.numpy as jnp

    w = state.info["world"]
    to = w.goal - w.pos
    err = jnp.arctan2(to[..., 1], to[..., 0]) - w.heading
    err = jnp.mod(err + jnp.pi, 2 * jnp.pi) - jnp.pi
    dist = jnp.linalg.norm(to, axis=-1)
    v = jnp.where(jnp.abs(err) < 0.5, 1.0, jnp.clip(0.5 * dist, 0.2, 1.0))
    return jnp.stack([v, jnp.clip(2.0 * err, -1.0, 1.0)], -1)


def measure(run: RunConfig, episodes: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from commq_mjx import metrics as M
    from commq_mjx.env import CommqNavEnv

    env = CommqNavEnv(run.scenario, run.community, run.control, run.discretizer, state=run.learner.state)
    keys = ("env/collision_onsets", "env/collisions", "env/min_separation", "env/filter_interventions",
            "env/filter_speed_cut", "env/obstacle_contacts", "env/wall_contacts")
    vstep = jax.vmap(env.step)

    @jax.jit
    def roll(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, episodes))

        def body(s, _):
            n = vstep(s, goal_seeking(s))
            out = {k: n.metrics.get(k, jnp.zeros(episodes)) for k in keys}
            out["running"] = s.done == 0
            return n, out

        sT, m = jax.lax.scan(body, s0, None, length=env.scenario.episode_steps)
        w = sT.info["world"]
        return m, w.arrived, w.arrival_step, w.task_labels

    m, arrived, arrival_step, labels = jax.tree.map(np.asarray, roll(jax.random.PRNGKey(seed)))
    run_mask = m["running"].astype(float)
    tot = lambda k: float((m[k] * run_mask).sum())
    succ = M.community_success(arrived, labels[0], env.scenario.num_communities)
    robot_steps = run_mask.sum() * env.num_robots
    t = np.where(arrival_step >= 0, arrival_step, np.nan) * env.dt
    return {
        "num_robots": env.num_robots, "num_communities": env.scenario.num_communities, "episodes": episodes,
        "control": dataclasses.asdict(env.control),
        "robot_arrival_rate": float(arrived.mean()),
        "success_rate": float(succ.mean()),
        "mean_arrival_time_s": float(np.nanmean(t)) if np.isfinite(t).any() else None,
        "last_arrival_time_s": float(np.nanmax(t)) if np.isfinite(t).any() else None,
        "collision_events": tot("env/collision_onsets") / episodes,
        "collision_pair_steps": tot("env/collisions") / episodes,
        "obstacle_contacts": (tot("env/obstacle_contacts") + tot("env/wall_contacts")) / episodes,
        "min_separation": float(np.where(run_mask > 0, m["env/min_separation"], np.inf).min()),
        "filter_interventions_per_robot_step": tot("env/filter_interventions") / max(robot_steps, 1),
        "filter_speed_cut_per_robot_step": tot("env/filter_speed_cut") / max(robot_steps, 1),
    }


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = cli.parse(ControllerArgs, argv)
    if not isinstance(args.episodes, int) or args.episodes < 1:
        raise ValueError(f"episodes={args.episodes!r} is invalid: allowed an integer >= 1")
    res = measure(validate(args.run), args.episodes, args.layout_seed)
    text = json.dumps(res, indent=1)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
