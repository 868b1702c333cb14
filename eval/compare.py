"""Compare learners and whole systems over seeds:
`python -m eval.compare [--quick] [--arms learners full] [--num-seeds 10] [--settings 20,3,0.3 ...]`.

An arm is a named set of overrides of the run config (`commq_mjx.experiment.arms`; more with
`--arm NAME:k=v,k=v` or an `arms:` section of the `--config` file). Every arm trains its seeds in
ONE compiled program, reusing a finished run of the same identity under `--runs-dir`, and is
evaluated with greedy episodes on layouts training never saw (`experiment.pipeline`); pairs
(community-aware arm vs its baseline) are compared per metric with intervals, permutation tests
and Benjamini-Hochberg q (`experiment.statistics`). Outputs go to `runs/compare/report/` by
default (`experiment.report`): comparison.{md,json,png}, learning_curves.png per setting and
summary.md across settings. `--merge` merges reports (`experiment.merge`), `--plan` lays out a
whole experiment as GPU jobs (`experiment.plan`), `--generalise` evaluates finished runs on
held-out variations.
"""

from __future__ import annotations

import dataclasses
import os
import re
import sys
from typing import Optional

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import RunConfig, from_dict, read_file, validate
from commq_mjx.experiment import plan as device_plan
from commq_mjx.experiment.arms import EXPERIMENTS, FULL_DEFAULTS, PAIRS, QUICK, QUICK_ARMS, QUICK_EPISODES
from commq_mjx.experiment.merge import merge_reports
from commq_mjx.experiment.pipeline import CompareOptions, compare, generalise, make_plan
from commq_mjx.experiment.report import REPORT_NAMES, wrote
from commq_mjx.run_evaluation import EvalError
from commq_mjx.runs import RunError, check_output_dir


@dataclasses.dataclass(frozen=True)
class CompareArgs(CompareOptions):
    """Train and evaluate several arms over seeds and compare them with confidence intervals."""

    quick: bool = False
    """A CPU form on the formation scenario (parallel paths; `experiment.arms.QUICK`: 4 robots, 2
    communities, a 20 m arena, 16 worlds x 600 steps, 2 seeds), sized so that a learner shows
    learning; its default arms are the controller, the IPPO system and its fair baseline
    (`experiment.arms.QUICK_ARMS`; README, "Comparison", has its timing). Any option given on the
    command line is honoured on top of it."""
    config: Optional[str] = None
    """A YAML or TOML run config for every arm; it may hold an `arms:` mapping of NAME: {field: value}."""
    merge: tuple[str, ...] = ()
    """Instead of running: merge the comparison.json reports in these folders (e.g. arms run in
    separate device calls) into one report per setting in --out, with summary.md across settings
    and generalisation.md from the generalisation.json reports found; nothing is trained. An arm
    held by several reports is kept once (the copy with more seeds, else the later one given)
    and said so."""
    plan: Optional[str] = None
    """Instead of running: lay out the experiment of this name (`experiment.arms.EXPERIMENTS`: paper)
    as device calls, print it and write plan.json and plan.md in --out. With --merge, the plan
    beside the merged report: estimated against measured seconds (--walls) and the claims' rows
    not run."""
    call: Optional[int] = None
    """With --plan: print the items of this call (1, 2, ...) still to run under --runs-dir, one
    line each, for `docs/gpu_run.sh paper K`."""
    measured: tuple[str, ...] = ()
    """With --plan: folders of one-arm comparison reports with wall times to estimate from
    (default: the committed device reports, docs/results/gpu-*/arms)."""
    done: tuple[str, ...] = ()
    """With --plan: folders of reports already made; the items they hold (of the plan's seeds,
    worlds, steps and episodes) go into no call, and --merge with the plan merges them."""
    job_limit: float = 540.0
    """With --plan: the most seconds one job may run (a cluster's job time limit, or a device's
    per-command limit); every call of the plan is packed under it."""
    gpu_budget: float = 1800.0
    """With --plan: the GPU seconds to spend; the plan says which calls fit in them."""
    walls: Optional[str] = None
    """With --merge and --plan: the wall times `docs/gpu_run.sh` wrote (runs/gpu/logs/walls.jsonl)."""
    generalise: bool = False
    """Instead of comparing: evaluate each arm's finished run (trained first if it is not there)
    without retraining on the held-out variations of `experiment.arms.GENERALISE` (dense and formation
    scenarios, 30/3, 60/6, detected communities); writes generalisation.{md,json} in --out."""


@dataclasses.dataclass(frozen=True)
class _Where:
    config: Optional[str] = None
    quick: bool = False


def _parse(argv: list[str]) -> tuple[CompareArgs, dict]:
    argv = cli.merge_repeated(["--num-seeds" if t == "--seeds" else t for t in argv],
                              ("--arms", "--arm", "--pair", "--settings", "--merge", "--measured", "--done"))
    where, _ = cli.parse(_Where, argv, known_only=True)
    base = RunConfig().replace(**FULL_DEFAULTS)
    if where.quick:
        base = base.replace(**QUICK)
    file_arms = {}
    if where.config:
        raw = read_file(where.config)
        file_arms = raw.pop("arms", {})
        if not isinstance(file_arms, dict):
            raise ValueError(f"arms={file_arms!r} in {where.config} is invalid: "
                             "allowed a mapping NAME: {field: value}")
        base = from_dict(raw, base)
    default = CompareArgs(run=base, episodes=QUICK_EPISODES if where.quick else CompareArgs.episodes,
                          arms=QUICK_ARMS if where.quick else CompareArgs.arms)
    loop = default.run.loop
    args = cli.parse(CompareArgs, argv, default=default, first=cli.help_first(
        "eval.compare",
        [("--quick", "the controller, the IPPO system and its fair baseline on a small world: a CPU form"),
         ("--arms pqn-system pqn-fair-baseline-system --num-seeds 5", "the default learner's fair pair, 5 seeds"),
         ("--merge runs/a/report runs/b/report --out runs/all/report", "arms run in separate calls, one report")],
        [("--arms NAME ...", f"arms or groups of arms (default {' '.join(default.arms)}); list below"),
         ("--steps N", f"training steps per world (default {loop.steps})"),
         ("--seed N", f"the first seed (default {loop.seed})"),
         ("--num-worlds N", f"worlds per seed (default {loop.num_worlds})"),
         ("--num-seeds N", f"seeds per arm (default {loop.num_seeds})"),
         ("--out DIR", "the report folder (default RUNS_DIR/report)"),
         ("--config FILE", "a YAML or TOML run config for every arm, with an optional arms: mapping")]))
    if args.plan is not None and args.plan not in EXPERIMENTS:
        raise ValueError(f"plan={args.plan!r} is invalid: allowed one of {sorted(EXPERIMENTS)}")
    for name in ("job_limit", "gpu_budget"):
        v = getattr(args, name)
        if not (isinstance(v, (int, float)) and 0 < v < float("inf")):
            raise ValueError(f"{name}={v!r} is invalid: allowed seconds > 0")
    if args.call is not None and args.plan is None:
        raise ValueError(f"call={args.call!r} is invalid without --plan: allowed with --plan NAME")
    return dataclasses.replace(args, run=validate(args.run)), file_arms


def _main(argv) -> int:
    args, file_arms = _parse(list(sys.argv[1:] if argv is None else argv))
    out = args.out or os.path.join(args.runs_dir, "report")
    if args.plan is not None and not args.merge:
        p = device_plan.make_plan(args.plan, args.job_limit, args.gpu_budget, args.measured or device_plan.MEASURED,
                                  args.done)
        if args.call is not None:
            print("\n".join(device_plan.call_lines(p, args.call, args.runs_dir)))
            return 0
        check_output_dir(out, "out", replaceable=REPORT_NAMES + _tags_in(out))
        device_plan.write(p, out)
        print(device_plan.markdown(p))
        print(f"wrote {os.path.join(out, 'plan.md')}, {os.path.join(out, 'plan.json')}", file=sys.stderr)
        return 0
    if args.merge:
        check_output_dir(out, "out", replaceable=REPORT_NAMES + _tags_in(out))
        expected, note = None, ""
        if args.plan is not None:
            p = device_plan.with_measured(device_plan.make_plan(args.plan, args.job_limit, args.gpu_budget,
                                                                args.measured or device_plan.MEASURED, args.done),
                                          device_plan.read_walls(args.walls))
            device_plan.write(p, out)
            expected = device_plan.expected_pairs(p, PAIRS)
            note = device_plan.missing_note(p)
        print(wrote(out, list(merge_reports(args.merge + args.done, out, expected=expected, missing_note=note))),
              file=sys.stderr)
        return 0
    plan = make_plan(args, file_arms)
    if args.generalise:
        generalise(plan)
        print(f"wrote {os.path.join(plan.out, 'generalisation.md')}", file=sys.stderr)
        return 0
    compare(plan)
    print(wrote(plan.out, list(plan.settings)), file=sys.stderr)
    return 0


def _tags_in(out: str) -> tuple[str, ...]:
    """The setting folders an earlier report wrote in `out`."""
    return tuple(n for n in (os.listdir(out) if os.path.isdir(out) else ()) if re.fullmatch(r"n\d+-k\d+-lam[\d.]+", n))


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError, EvalError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
