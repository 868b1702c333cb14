"""The control layer alone, under the scripted goal-seeking policy (no learner):
`python -m eval.controller [--num-robots 40 --num-communities 5] [--episodes 64] [--factors 2 2.5 3]`.

Prints the evaluation's metrics of the scripted policy under the configured control layer and,
with `--factors`, the success within each time-limit factor c (`commq_mjx.controller_episodes`;
docs/CONTROL.md reads them).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Annotated, Optional

import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.config import RunConfig, validate
from commq_mjx.controller_episodes import measure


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


def _main(argv) -> int:
    args = cli.parse(ControllerArgs, list(sys.argv[1:] if argv is None else argv))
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
