"""Evaluate a trained run: `python -m eval.evaluate RUN_DIR [--episodes 8] [overrides]`.

Restores the run's latest (or best, or `--step N`) checkpoint, runs greedy episodes from fresh
random layouts (seeds training never used) for every seed of the run in one program, and writes
`metrics.json` plus figures to RUN_DIR/eval/ (or --out), and prints the metrics as a short
table. The world can be changed from the one trained on by the same flags training takes
(`--num-robots 40 --num-communities 5`, `--scenario dense`, `--control.safety-filter`, `--lam`,
...) where the learner allows it (`commq_mjx.run_evaluation`).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Annotated

import jax
import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import CommunityConfig, ControlConfig, RunConfig, ScenarioConfig
from commq_mjx.run_evaluation import EvalArgs, EvalError, evaluate, result_table
from commq_mjx.runs import RunError, stored_run


@dataclasses.dataclass(frozen=True)
class EvalCLI:
    """Evaluate a checkpoint with greedy episodes, on the world it was trained on or another."""

    args: Annotated[EvalArgs, tyro.conf.arg(name="")]
    scenario: ScenarioConfig = dataclasses.field(default_factory=ScenarioConfig)
    """The world (default: the run's); e.g. --num-robots 40 --num-communities 5 --scenario dense."""
    community: CommunityConfig = dataclasses.field(default_factory=CommunityConfig)
    """The community layer (default: the run's); e.g. --lam 0.6 --label-source detected."""
    control: ControlConfig = dataclasses.field(default_factory=ControlConfig)
    """The control layer (default: the run's); e.g. --control.safety-filter --exchange False."""


# Parts of the run config the checkpoint fixes: the learner's and its training's.
FIXED_PARTS = {"discretizer": "a learner option", "learner": "a learner option", "loop": "a training-loop option"}


def _refuse_fixed_options(unknown: list[str], trained: RunConfig) -> None:
    fields = cli.option_fields(RunConfig)
    for tok in unknown:
        flag = tok.split("=", 1)[0]
        field = fields.get(flag)
        if field is not None and field.split(".")[0] in FIXED_PARTS:
            value = trained
            for name in field.split("."):
                value = getattr(value, name)
            raise EvalError(f"{flag} is {FIXED_PARTS[field.split('.')[0]]} ({field}={value!r} in this run) and "
                            f"cannot be overridden at evaluation: allowed options of scenario, community and control")


RUN_PARTS = (ScenarioConfig, CommunityConfig, ControlConfig)  # their defaults are the run's


def _help(argv: list[str]) -> None:
    """Prints --help and exits. The world's options default to the run's values, not the training
    defaults: with a readable RUN_DIR, --help shows that run's; without, it says so."""
    trained = None
    try:
        pre, _ = cli.parse(EvalCLI, [a for a in argv if a not in ("-h", "--help")], known_only=True)
        trained, _ = stored_run(pre.args.checkpoint, best=pre.args.best, step=pre.args.step)
    except (cli.UsageError, RunError, CheckpointError, ValueError, OSError):
        pass
    if trained is None:
        cli.parse(EvalCLI, argv, run_parts=RUN_PARTS, run_hint="(default: the run's value)")
    default = EvalCLI(args=EvalArgs(pre.args.checkpoint), scenario=trained.scenario, community=trained.community,
                      control=trained.control)
    cli.parse(EvalCLI, argv, default=default, run_parts=RUN_PARTS, run_hint=lambda v: f"(default: the run's, {v})")


def _parse(argv: list[str]) -> EvalArgs:
    if cli.has_flag(argv[:argv.index("--")] if "--" in argv else argv, "-h", "--help"):
        _help(argv)
    pre, unknown = cli.parse(EvalCLI, argv, known_only=True)
    trained, _ = stored_run(pre.args.checkpoint, best=pre.args.best, step=pre.args.step)
    _refuse_fixed_options(unknown, trained)
    default = EvalCLI(args=EvalArgs(pre.args.checkpoint), scenario=trained.scenario, community=trained.community,
                      control=trained.control)
    parsed = cli.parse(EvalCLI, argv, default=default)
    parts = {p: getattr(parsed, p) for p in ("scenario", "community", "control")}
    return dataclasses.replace(parsed.args, overrides=parts)


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if cli.flag_value(argv, "--device") == "cpu":
        os.environ["JAX_PLATFORMS"] = "cpu"
    args = _parse(argv)
    if args.device == "gpu":
        if not any(d.platform == "gpu" for d in jax.devices()):
            raise EvalError(f"device='gpu' is invalid here: JAX sees only {[str(d) for d in jax.devices()]}")
    result = evaluate(args, progress=True)
    print(result_table(result))
    out = args.out or os.path.join(args.checkpoint, "eval")
    figs = ", figures" if args.figures else ", beside the earlier evaluation's figures" if result["figures"] else ""
    print(f"wrote {out} (metrics.json{figs}; checkpoint step "
          f"{result['checkpoint_step']})", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (EvalError, RunError, CheckpointError, ValueError, OSError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
