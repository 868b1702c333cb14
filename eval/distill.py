"""The table's upper bound: `python -m eval.distill RUN_DIR [--episodes 64] [--eval-episodes 16]`.

Distils a deep run's greedy policy (PQN, DQN) into the tabular learner's own discrete state
(`commq_mjx.distill`: per table state the action the network takes most often over `episodes`
episodes per seed), then evaluates that table as a fixed policy beside the network on other
held-out layouts, every seed of the run in one program. Prints success, the aliasing (states and
decisions where the network's action is not unanimous) and the features that separate the
network's actions inside those states; writes distill.json in RUN_DIR/distill/ (or --out).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Annotated, Optional

import jax
import numpy as np
import tyro
import yaml

from commq_mjx import cli, distill, evaluation
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.checks import check_part
from commq_mjx.config.world import Scheme
from commq_mjx.runs import RunError, stored_run


@dataclasses.dataclass(frozen=True)
class DistillArgs:
    """Distil a deep run's greedy policy into the table's state and evaluate that table."""

    run_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """A run directory of a deep learner (pqn, dqn) written by `python -m train.train`."""
    episodes: int = 64
    """Greedy episodes per seed the table is distilled from."""
    seed: int = 777
    """Seed of the distillation's layouts (neither training's nor the evaluation's)."""
    eval_episodes: int = 16
    """Greedy episodes per seed on which the network and its table are compared."""
    eval_seed: int = 12345
    """Seed of the comparison's layouts."""
    scheme: Optional[Scheme] = None
    """The table's discretizer scheme (`--discretizer.scheme` of a run); default the run's own,
    so that one deep run bounds every state design."""
    set: tuple[str, ...] = ()
    """Discretizer fields of the table's state, each FIELD=VALUE in YAML (e.g. turn_edge=null
    'speed_edges=[]'), applied after --scheme."""
    out: Optional[str] = None
    """Output folder; default RUN_DIR/distill (RUN_DIR/distill-SCHEME with --scheme)."""

    def check(self) -> None:
        for name in ("episodes", "eval_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 1 <= v <= 1_000_000:
                raise ValueError(f"{name}={v!r} is invalid: allowed an integer in [1, 1000000]")


def run_distill(args: DistillArgs) -> dict:
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

    args.check()
    trained, _ = stored_run(args.run_dir)
    if args.scheme is not None:
        trained = trained.replace(**{"discretizer.scheme": args.scheme})
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep or not field:
            raise ValueError(f"set={item!r} is invalid: allowed FIELD=VALUE (a discretizer field)")
        trained = trained.replace(**{f"discretizer.{field}": yaml.safe_load(value)})
    check_part(trained.discretizer, "discretizer")
    if trained.learner.name not in ("pqn", "dqn"):
        raise ValueError(f"run_dir={args.run_dir!r} is invalid: allowed a run of a deep Q-learner (pqn, dqn); "
                         f"this one's learner is {trained.learner.name!r}")
    env, agent = training.build(trained)
    with RunCheckpoints(args.run_dir, create=False) as ck:
        packed, meta = ck.restore({"agent": training.agent_template(agent, trained.loop.num_seeds)}, partial=True)
    community = trained.learner.state == "community"
    print(f"distilling {trained.loop.num_seeds} seed(s) of {args.run_dir} (step {meta['step']}) from "
          f"{args.episodes} episodes each into {env.num_states} table states...", file=sys.stderr, flush=True)
    d = distill.distill(env, agent, packed["agent"], args.episodes, jax.random.PRNGKey(args.seed), community)
    table_run = trained.replace(**{"learner.name": "tabular", "learner.td_lambda": 0.0, "loop.rollout_steps": 1})
    _, table_agent = training.build(table_run)
    tables = distill.table_states(table_agent, d.table, env.num_actions)
    key = jax.random.PRNGKey(args.eval_seed)
    print("evaluating the network and its table on held-out layouts...", file=sys.stderr, flush=True)
    deep = evaluation.summarize_seeds(env, *evaluation.make_rollout(env, agent, args.eval_episodes, False)(
        packed["agent"], key)[1:])
    table = evaluation.summarize_seeds(env, *evaluation.make_rollout(env, table_agent, args.eval_episodes, False)(
        tables, key)[1:])
    keys = ("success_rate", "robot_arrival_rate", "formation_error", "collision_events", "path_efficiency")
    mean = lambda rows, k: float(np.mean([r[k] for r in rows if r[k] is not None])) if rows else None
    result = {"run_dir": args.run_dir, "learner": trained.learner.agent, "checkpoint_step": meta["step"],
              "num_robots": trained.scenario.num_robots, "num_communities": trained.scenario.num_communities,
              "lam": trained.community.lam, "scheme": trained.discretizer.scheme,
              "num_states": env.num_states, "num_actions": env.num_actions,
              "episodes": args.episodes, "seed": args.seed, "eval_episodes": args.eval_episodes,
              "eval_seed": args.eval_seed, "device": str(jax.devices()[0]),
              "network": {k: mean(deep, k) for k in keys}, "table": {k: mean(table, k) for k in keys},
              "per_seed": [{"network": {k: a[k] for k in keys}, "table": {k: b[k] for k in keys}}
                           for a, b in zip(deep, table)],
              "aliasing": d.aliasing, "separating_features": d.separating}
    out = args.out or os.path.join(args.run_dir, "distill" if args.scheme is None else f"distill-{args.scheme}")
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "distill.json"), json.dumps(result, indent=1, default=str) + "\n")
    np.save(os.path.join(out, "table.npy"), d.table)
    a = d.aliasing
    print("| policy | success | robot arrival | formation error (m) | collisions |\n|---|---|---|---|---|\n"
          + "\n".join(f"| {name} | {r['success_rate']:.3f} | {r['robot_arrival_rate']:.3f} | "
                      f"{r['formation_error']:.2f} | {r['collision_events']:.2f} |"
                      for name, r in (("network", result["network"]), ("its table", result["table"])))
          + f"\n\n{a['visited_states']:.0f} of {env.num_states} table states visited; the network's action is split "
            f"in {a['split_states']:.1%} of them, holding {a['split_decisions']:.1%} of its decisions; one action "
            f"per state agrees with {a['agreement']:.1%} of its decisions\nfeatures that separate its actions "
            "inside split states (between-action share of their variance): "
          + ", ".join(f"{r['feature']} {r['between_action_share']:.2f}" for r in d.separating[:6])
          + f"\nwrote {os.path.join(out, 'distill.json')}")
    return result


def main(argv=None) -> int:
    args = lambda: cli.parse(DistillArgs, list(sys.argv[1:] if argv is None else argv))
    return cli.run_command(lambda: run_distill(args()) and 0, (ValueError, OSError, RunError, CheckpointError))


if __name__ == "__main__":
    cli.exit_process(main())
