"""Why a tabular run's greedy policy swings: `python -m eval.tabular_diagnosis RUN_DIR [--episodes 8]`.

For seed 0 of the run, at every checkpoint kept under RUN_DIR/latest/: the greedy policy's reach,
its TD error by state group and the greedy actions that changed (`commq_mjx.tabular_diagnosis`).
Writes diagnosis.json beside the printed table. docs/TABULAR.md reads its numbers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Annotated, Optional

import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError, write_text_atomic
from commq_mjx.runs import RunError
from commq_mjx.tabular_diagnosis import diagnose


@dataclasses.dataclass(frozen=True)
class DiagnosisArgs:
    """Diagnose a tabular run from its kept checkpoints."""

    run_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """A tabular run directory (trained with --keep large enough to hold its history)."""
    episodes: int = 8
    """Greedy episodes per checkpoint (held-out layouts, the same for every checkpoint)."""
    seed: int = 12345
    """Seed of those layouts."""
    out: Optional[str] = None
    """Where to write diagnosis.json (default RUN_DIR/diagnosis.json)."""


def _main(argv) -> int:
    args = cli.parse(DiagnosisArgs, list(sys.argv[1:] if argv is None else argv))
    res = diagnose(args.run_dir, args.episodes, args.seed)
    out = args.out or os.path.join(args.run_dir, "diagnosis.json")
    write_text_atomic(out, json.dumps(res, indent=1))
    keys = ("step", "states_visited", "share_in_top20", "td_abs", "td_abs_clear", "td_abs_robot", "td_abs_held",
            "median_gap_top50", "greedy_flips_top50")
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for r in res["checkpoints"]:
        print("| " + " | ".join("" if r.get(k) is None else f"{r[k]:.3g}" for k in keys) + " |")
    print(json.dumps(res["batch"]), f"\nwrote {out}")
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
