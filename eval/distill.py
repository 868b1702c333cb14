"""The table's upper bound: `python -m eval.distill RUN_DIR [--episodes 64] [--eval-episodes 16]`.

Distils a deep run's greedy policy (PQN, DQN) into the tabular learner's own discrete state and
evaluates that table beside the network on other held-out layouts (`commq_mjx.distill`). Prints
success, the aliasing (states and decisions where the network's action is not unanimous) and the
features that separate the network's actions inside those states; writes distill.json in
RUN_DIR/distill/ (or --out).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Annotated, Optional

import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config.parts import Scheme
from commq_mjx.distill import distill_run
from commq_mjx.runs import RunError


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


def _main(argv) -> int:
    args = cli.parse(DistillArgs, list(sys.argv[1:] if argv is None else argv))
    r = distill_run(args.run_dir, args.episodes, args.seed, args.eval_episodes, args.eval_seed, args.out,
                    args.scheme, args.set)
    a, states = r["aliasing"], r["num_states"]
    print("| policy | success | robot arrival | formation error (m) | collisions |\n|---|---|---|---|---|\n"
          + "\n".join(f"| {name} | {m['success_rate']:.3f} | {m['robot_arrival_rate']:.3f} | "
                      f"{m['formation_error']:.2f} | {m['collision_events']:.2f} |"
                      for name, m in (("network", r["network"]), ("its table", r["table"])))
          + f"\n\n{a['visited_states']:.0f} of {states} table states visited; the network's action is split "
            f"in {a['split_states']:.1%} of them, holding {a['split_decisions']:.1%} of its decisions; one action "
            f"per state agrees with {a['agreement']:.1%} of its decisions\nfeatures that separate its actions "
            "inside split states (between-action share of their variance): "
          + ", ".join(f"{f['feature']} {f['between_action_share']:.2f}" for f in r["separating_features"][:6])
          + f"\nwrote {r['wrote']}")
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (ValueError, OSError, RunError, CheckpointError))


if __name__ == "__main__":
    cli.exit_process(main())
