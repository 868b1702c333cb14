"""Benchmarks (not tests): print a table and write JSON.

  python -m bench env   [--batch 1024 4096 16384] [--robots 30] [--neighbors all_pairs grid] [--out ...]
  python -m bench train [--batch 4096] [--robots 30] [--out docs/bench_train.json]
  python -m bench control [--batch 4096] [--robots 30 100] [--out docs/bench_control.json]
  python -m bench scaling [--devices 1 2 4 8] [--worlds-per-device 4096] [--out ...]
  python -m bench solution [--arm dqn-system] [--robots 40] [--communities 5] [--seeds 10]
  python -m bench fused [--arms pqn-system pqn-fair-baseline-system] [--ways alone fused]

Each subcommand's options are the fields of its parameters in `commq_mjx.benchmarks` (one module
per benchmark), which measures; this file is its command line (`commq-bench`).
"""

from __future__ import annotations

import json
import sys
from typing import Annotated, Union

import tyro

from commq_mjx import benchmarks, cli, driver
from commq_mjx.checkpoint import CheckpointError, write_text_atomic
from commq_mjx.runs import RunError

# Each subcommand is one benchmark of `benchmarks.BENCHMARKS`, its options the fields of its parameters.
Bench = Union[tuple(Annotated[params, tyro.conf.subcommand(name)]  # type: ignore[valid-type]
                    for name, (params, _) in benchmarks.BENCHMARKS.items())]


def _main(argv) -> int:
    params = cli.parse(Bench, list(sys.argv[1:] if argv is None else argv))
    finished: list[dict] = []  # appended to as each row is measured
    try:
        result = benchmarks.run(params, train=driver.train, train_arms=driver.train_arms, rows=finished)
    except KeyboardInterrupt:
        if not finished:
            raise
        how = f"interrupted ({cli.interruption()}) after {len(finished)} row(s)"
        _write(params, benchmarks.result(list(finished), partial=f"{how}; the rest were not measured"))
        where = f"; wrote them to {params.out}, marked partial" if params.out else ""
        raise cli.Interrupted(f"{how}: the rows above are the ones finished{where}") from None
    _write(params, result)
    return 0


def _write(params, result: dict) -> None:
    benchmarks.print_table(result)
    if params.out:  # through a temporary file: an interrupted write leaves no half-written JSON
        write_text_atomic(params.out, json.dumps(result, indent=1) + "\n")


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (ValueError, OSError, RunError, CheckpointError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
