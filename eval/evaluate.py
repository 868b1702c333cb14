"""Evaluate a trained run: `python -m eval.evaluate RUN_DIR [--episodes 8] [overrides]`.

Restores the run's latest (or best) checkpoint, runs greedy episodes from fresh random layouts
(seeds training never used) for every seed of the run in one program, and writes
`metrics.json` plus figures to RUN_DIR/eval/ (or --out). The world can be changed from the one
trained on by the same flags training takes (`--num-robots 40 --num-communities 5`,
`--scenario dense`, `--control.safety-filter`, `--lam`, ...) where the learner allows it. The
checkpoint is only read; outputs are written to a temporary folder and moved into place when
complete, and --out never replaces a folder holding anything but an earlier evaluation.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import tempfile
from typing import Annotated, Literal, Optional

import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import CommunityConfig, ControlConfig, RunConfig, ScenarioConfig, apply_overrides, validate
from commq_mjx.runs import METRICS_FILE, RunError, check_output_dir, read_metrics, stored_run, swap_in

FIGURES = ("layout.png", "trajectories.png", "episode.gif", "learning_curve.png", "path_efficiency.png",
           "cooperation.png")
OUTPUTS = ("metrics.json",) + FIGURES


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate a checkpoint with greedy episodes."""

    checkpoint: tyro.conf.Positional[str]
    """A run directory written by `python -m train.train`."""
    episodes: int = 8
    """Greedy episodes per seed, run in parallel from fresh random layouts."""
    seed: int = 12345
    """Seed of the evaluation layouts (training never used it)."""
    device: Literal["cpu", "gpu"] = "cpu"
    """Where to run; 'gpu' fails when JAX sees no GPU."""
    out: Optional[str] = None
    """Output folder; default RUN_DIR/eval."""
    best: bool = False
    """Restore the best checkpoint instead of the latest."""
    figures: bool = True
    """Draw the figures and the animation (of the first seed)."""
    overrides: Annotated[dict, tyro.conf.Suppress] = dataclasses.field(default_factory=dict)
    """Fields (dotted, e.g. {'scenario.num_robots': 40}) or whole parts of the run config to
    change for the evaluation; the run's config otherwise."""

    def check(self) -> None:
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"episodes={self.episodes!r} is invalid: allowed an integer >= 1")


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


class EvalError(RuntimeError):
    pass


def eval_run(trained: RunConfig, overrides: dict) -> RunConfig:
    """The run config to evaluate: the trained one with world fields replaced, checked against
    what the learner can take (its state and discretizer fixed; the same robot count for
    per-robot Q-tables)."""
    fixed = [k for k in overrides if k.split(".")[0] not in ("scenario", "community", "control")]
    if fixed:
        raise EvalError(f"{fixed[0]} cannot change at evaluation: allowed fields of scenario, community, control")
    run = validate(apply_overrides(trained, overrides))
    tables = trained.learner.tabular.tables if trained.learner.name == "tabular" else "shared"
    if tables == "per_robot" and run.scenario.num_robots != trained.scenario.num_robots:
        raise EvalError(f"num_robots={run.scenario.num_robots} is invalid for this run: its learner keeps one "
                        f"Q-table per robot, so it evaluates on {trained.scenario.num_robots} robots only")
    return run


def learning_summary(run_dir: str) -> dict:
    """Training curves from metrics.jsonl (per seed)."""
    rows = read_metrics(os.path.join(run_dir, METRICS_FILE))
    curves: dict[int, dict] = {}
    for r in rows:
        c = curves.setdefault(r.get("seed", 0), {"env_steps": [], "episode_return": [], "mean_reward": [],
                                                 "individual_reward": []})
        c["env_steps"].append(r["train/env_steps"])
        c["episode_return"].append(r.get("train/episode_return"))
        c["mean_reward"].append(r.get("train/mean_reward"))
        c["individual_reward"].append(r.get("reward/individual"))
    return {"learning_curves": {str(k): v for k, v in curves.items()}} if curves else {}


def evaluate(args: EvalArgs, trained: RunConfig | None = None) -> dict:
    """Evaluates every seed of the run; returns the mean over seeds with `per_seed` beside it."""
    import jax

    from commq_mjx import evaluation, training
    from commq_mjx.checkpoint import RunCheckpoints

    args.check()
    run_dir = args.checkpoint
    if trained is None:
        trained, _ = stored_run(run_dir, best=args.best)
    run = eval_run(trained, args.overrides)
    out = args.out or os.path.join(run_dir, "eval")
    check_output_dir(out, "out", run_dir=run_dir if args.out else None, replaceable=OUTPUTS)

    env_t, agent_t = training.build(trained)
    loop = trained.loop
    template = training.to_host(training.pack(env_t, training.init_carry(
        env_t, agent_t, loop.num_worlds, training.seed_keys(0, loop.num_seeds))))
    with RunCheckpoints(run_dir, create=False) as ck:
        packed, meta = ck.restore(template, best=args.best)
    env, agent = training.build(run)
    rollout = evaluation.make_rollout(env, agent, args.episodes, trajectories=args.figures)
    first, traj, final = rollout(packed["agent"], jax.random.PRNGKey(args.seed))
    per_seed = evaluation.summarize_seeds(env, traj, final)
    seeds = [loop.seed + k for k in range(loop.num_seeds)]
    result = {
        "agent": trained.learner.agent, "scenario": run.scenario.name, "train_scenario": trained.scenario.name,
        "num_robots": run.scenario.num_robots, "num_communities": run.scenario.num_communities,
        "lam": env.lam, "episodes": args.episodes, "eval_seed": args.seed, "train_seeds": seeds,
        "checkpoint_step": meta["step"], "best": args.best, "code_version": meta.get("code_version"),
        "device": str(jax.devices()[0]), "control": dataclasses.asdict(run.control),
        **evaluation.mean_over_seeds(per_seed), "per_seed": per_seed, **learning_summary(run_dir),
    }
    parent = os.path.dirname(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".eval-", dir=parent)
    try:
        os.chmod(tmp, 0o755)
        with open(os.path.join(tmp, "metrics.json"), "w") as f:
            json.dump(result, f, indent=1, allow_nan=False, default=lambda x: None)
        if args.figures:
            from eval import figures

            one = lambda tree: jax.tree.map(lambda x: x[0], tree)
            figures.draw_all(env, one(first), one(traj), one(final), result, tmp)
        swap_in(tmp, out)  # over an earlier evaluation at most: check_output_dir allowed nothing else
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def _parse(argv: list[str]) -> EvalArgs:
    if cli.has_flag(argv, "-h", "--help"):
        cli.parse(EvalCLI, argv)  # prints the help and exits
    pre, _ = cli.parse(EvalCLI, argv, known_only=True)
    trained, _ = stored_run(pre.args.checkpoint, best=pre.args.best)
    default = EvalCLI(args=EvalArgs(pre.args.checkpoint), scenario=trained.scenario, community=trained.community,
                      control=trained.control)
    parsed = cli.parse(EvalCLI, argv, default=default)
    parts = {p: getattr(parsed, p) for p in ("scenario", "community", "control")}
    return dataclasses.replace(parsed.args, overrides=parts)


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if cli.flag_value(argv, "--device") == "cpu" or not cli.has_flag(argv, "--device"):
        os.environ["JAX_PLATFORMS"] = "cpu"
    args = _parse(argv)
    if args.device == "gpu":
        import jax

        if not any(d.platform == "gpu" for d in jax.devices()):
            raise EvalError(f"device='gpu' is invalid here: JAX sees only {[str(d) for d in jax.devices()]}")
    result = evaluate(args)
    keys = ("success_rate", "robot_arrival_rate", "completion_time", "path_efficiency", "formation_error",
            "collision_events", "conflict_rate", "min_separation", "individual_return", "messages_per_step")
    print(json.dumps({k: result[k] for k in keys}, indent=1))
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (EvalError, RunError, CheckpointError, ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
