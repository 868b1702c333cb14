"""Batched training: `python -m train.train --help` (or `commq-train --help`) lists every option.

Every option is a field of the run config (`commq_mjx.config.RunConfig`), nested flags such as
`--community.collision-penalty 2` or `--control.safety-filter`, with short aliases for the
common ones (`--agent`, `--num-robots`, `--num-worlds`, `--steps`, `--lam`, `--seed`, ...).
`--config FILE` loads a YAML or TOML run config (flags override it); `--print-config` prints the
resolved config and exits; `--resume` continues a run from its own stored config.

The run itself (run directory, resume, logs, checkpoints, the loop) is `commq_mjx.driver.train`;
this file is its command line.
"""

from __future__ import annotations

import dataclasses
import sys
import time

LAUNCH = time.perf_counter()  # as early as this module is imported: "launch" in the start-up timings
from typing import Annotated, Literal, Optional

import tyro

from commq_mjx import agents, cli, driver
from commq_mjx.agents import aliases
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import RunConfig, dump_yaml, load_file, validate
from commq_mjx.experiment.arms import fixed_policy_loop
from commq_mjx.runs import RunError, stored_run

AGENTS = Literal[tuple(aliases())]  # type: ignore[valid-type]


def _agent_help() -> str:
    """--agent's help, from the registered learners (a learner added later is listed too)."""
    seen = {"community": "community state and reward", "independent": "independent state"}
    said = ", ".join(f"'{a}' ({name}, {seen.get(state, state)})" if agents.learns(name)
                     else f"'{a}' ({name}: a fixed policy, trained one chunk for its checkpoint)"
                     for a, (name, state) in aliases().items())
    return f"Short for a learner and the state it sees: {said}."


def _help_first() -> str:
    """Examples and the everyday options, with today's defaults, before the groups of --help."""
    d = RunConfig()
    return cli.help_first(
        "train.train",
        [("", f"the default run ({d.learner.agent}, {d.loop.num_worlds} worlds x {d.loop.steps} steps; "
              f"2-4 min on a 2-core CPU)"),
         ("--agent community --seed 1", "the paper's tabular learner (Formula 3), another seed"),
         ("--out runs/a --steps 8000 --resume", "continue the run in runs/a to 8000 steps")],
        [("--agent NAME", f"the learner (default {d.learner.agent}; the paper's is community); list below"),
         ("--steps N", f"training steps per world (default {d.loop.steps})"),
         ("--seed N", f"the first seed (default {d.loop.seed})"),
         ("--num-worlds N", f"worlds per seed, trained in parallel (default {d.loop.num_worlds})"),
         ("--num-seeds N", f"independent seeds in one program (default {d.loop.num_seeds})"),
         ("--out DIR", "the run directory (default checkpoints/<agent>-<scenario>-n<N>-k<K>-s<seed>...)"),
         ("--config FILE", "a YAML or TOML run config, or a preset (table1); flags go on top")])


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train a community-aware (or independent baseline) Q-learner on batched MJX worlds. The
    default learner is PQN (`--agent pqn`); the paper's is the table, `--agent community`."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    agent: Annotated[Optional[AGENTS], tyro.conf.arg(metavar="{" + ",".join(aliases()) + "}",
                                                     help=_agent_help(), help_behavior_hint="(default: "
                                                     "--learner.name and --learner.state)")] = None
    out: Optional[str] = None
    """Run directory; default checkpoints/<agent>-<scenario>-n<N>-k<K>-s<seed>, with -c<hash> where other
    options differ from their defaults (loop.steps, checkpoint_every and keep aside), so that runs with
    different options never share one. One command at a time trains in it (RUN_DIR/.lock)."""
    resume: bool = False
    """Continue the run in `out` from its latest checkpoint, with its stored config (flags may
    change only loop.steps, loop.checkpoint_every and loop.keep); a run.yaml edited or deleted
    since the checkpoint is refused."""
    overwrite: bool = False
    """Replace an existing run directory at `out` (swapped in once the new run has saved)."""
    config: Optional[str] = None
    """A YAML or TOML run config to start from; flags override its values."""
    print_config: bool = False
    """Print the resolved run config (YAML) and exit without training."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = True
    """Write TensorBoard events to RUN_DIR/tb/ beside metrics.jsonl (view them with `tensorboard
    --logdir RUN_DIR/tb`, from `pip install 'commq_mjx[tensorboard]'`)."""
    distributed: bool = False
    """Call jax.distributed.initialize() first, for one process per host of a multi-host run
    (under SLURM, Open MPI and the other clusters JAX knows, it finds the rest itself)."""
    coordinator: Optional[str] = None
    """With --distributed: host:port of process 0 (default: found by JAX or JAX_COORDINATOR_ADDRESS)."""
    num_processes: Optional[int] = None
    """With --distributed: the number of processes (default: found by JAX)."""
    process_id: Optional[int] = None
    """With --distributed: this process's index (default: found by JAX)."""


@dataclasses.dataclass(frozen=True)
class _Where:
    """The options that decide where the run config comes from, read before the rest."""

    config: Optional[str] = None
    out: Optional[str] = None
    resume: bool = False


def _parse(argv: list[str]) -> TrainArgs:
    where, _ = cli.parse(_Where, argv, known_only=True)
    base = RunConfig()
    if where.config:
        if where.resume:
            raise cli.UsageError("config is invalid with --resume: a resumed run keeps its own config "
                                 "(pass the options it may change as flags)")
        base = load_file(where.config)
    out = where.out
    if where.resume:
        if out is None:  # where the run of these options went (kept: the stored run, its epsilon
            # schedule resolved from its first loop.steps, would name another folder with a longer one)
            given = cli.parse(TrainArgs, argv, first=_help_first())
            out = driver.default_run_dir(validate(cli.apply_agent_alias(given.run, given.agent, argv)))
        base, _ = stored_run(out)
    args = cli.parse(TrainArgs, argv, default=TrainArgs(run=base), first=_help_first())
    run = validate(cli.apply_agent_alias(args.run, args.agent, argv))
    out = args.out or out or driver.default_run_dir(run)  # named by the options as given: --resume finds it
    if not where.resume and not agents.learns(run.learner.name) and run.loop.steps > run.loop.chunk:
        print(f"{run.learner.name} learns nothing: training it for one chunk ({run.loop.chunk} steps), for its "
              f"checkpoint and the one point of its flat learning curve, not loop.steps={run.loop.steps}",
              file=sys.stderr)
        run = validate(fixed_policy_loop(run))
    return dataclasses.replace(args, run=run, out=out)


def _main(argv) -> int:
    args = _parse(list(sys.argv[1:] if argv is None else argv))
    if args.print_config:
        print(dump_yaml(args.run), end="")
        return 0
    if args.distributed:
        driver.init_distributed(args.coordinator, args.num_processes, args.process_id)
    run_dir = args.out
    driver.train(args.run, run_dir, resume=args.resume, overwrite=args.overwrite, progress=args.progress,
                 tensorboard=args.tensorboard, launched=LAUNCH)
    if driver.is_primary():
        print(driver.summary_table(driver.read_summary(run_dir)))
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
