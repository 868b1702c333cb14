"""`bench solution`: the wall clock from launch until one arm's mean greedy success reaches a
target, compilation and the greedy evaluations included."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from typing import Callable, Optional

import jax
import numpy as np

from commq_mjx import metrics
from commq_mjx.config import RunConfig, apply_overrides, validate
from commq_mjx.experiment.arms import ARMS
from commq_mjx.runs import CURVE_FILE, SUMMARY_FILE, read_metrics


@dataclasses.dataclass(frozen=True)
class SolutionBench:
    """Wall clock until the greedy success of one arm reaches a target."""

    arm: str = "pqn-system"
    """An arm of `commq_mjx.experiment.arms.ARMS` (default: the community PQN system)."""
    robots: int = 40
    """Robots per world."""
    communities: int = 5
    """Communities."""
    lam: float = 0.6
    """community.lam."""
    seeds: int = 10
    """Seeds trained in one program."""
    worlds: int = 512
    """Worlds per seed (default: the count `bench worlds` chose, docs/BENCHMARKS.md "Worlds per seed")."""
    steps: int = 6000
    """Training steps (default: the PQN family's budget, `LearnerSpec.max_steps`)."""
    eval_every: int = 250
    """Steps between greedy evaluations."""
    eval_episodes: int = 8
    """Greedy episodes per evaluation."""
    target: float = 0.95
    """The mean greedy success that counts as a solution."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def solution_point(curve: list[dict], target: float, min_rise: float = 0.05) -> dict:
    """Where a run's greedy curve (curve.jsonl rows, one per (step, seed)) is solved and stays
    solved: the mean success over the seeds at each evaluation step, the first step from which
    it stays >= `target` to the end of the run; else, if the curve rises by at least `min_rise` to
    its plateau, the first step from which it stays 90 % of the way there
    (`metrics.convergence`); else none. The first evaluation at >= `target` at all is kept beside
    it (`first_touch_*`): a curve that touches the target and falls back is not solved there.
    `wall_s` is the time since launch where the curve has it (`time/since_launch_s`), else since
    training began; compilation and every greedy evaluation before it are included."""
    steps = sorted({r["train/env_steps"] for r in curve})
    mean = [float(np.mean([r["eval/success_rate"] for r in curve if r["train/env_steps"] == s])) for s in steps]
    key = "time/since_launch_s" if all("time/since_launch_s" in r for r in curve) else "time/wall_s"
    wall = [max(r[key] for r in curve if r["train/env_steps"] == s) for s in steps]
    conv = metrics.convergence(mean, steps)
    out = {"curve_steps": steps, "curve_success": mean, "curve_wall_s": wall, "plateau_success": conv["plateau"],
           "reached": "never", "at_step": None, "wall_s_to_solution": None, "success_there": None,
           "first_touch_step": None, "first_touch_wall_s": None}
    touch = next((i for i, m in enumerate(mean) if m >= target), None)
    if touch is not None:
        out.update(first_touch_step=steps[touch], first_touch_wall_s=wall[touch])
    hit = metrics.stays_from(mean, target)
    how = f"success >= {target} to the end"
    rises = conv["plateau"] is not None and conv["plateau"] - mean[0] >= min_rise
    if hit is None and rises and conv["steps_to_convergence"] is not None:
        hit, how = steps.index(conv["steps_to_convergence"]), "90 % of the plateau to the end"
    if hit is not None:
        out.update(reached=how, at_step=steps[hit], wall_s_to_solution=wall[hit], success_there=mean[hit])
    return out


def bench_run(arm: str, args) -> RunConfig:
    """The run config of one built-in arm at the benchmark's setting, seeds, worlds, steps and
    evaluations (the fields `SolutionBench` and `FusedBench` share), checked."""
    return validate(apply_overrides(RunConfig(), {
        **ARMS[arm], "scenario.num_robots": args.robots, "scenario.num_communities": args.communities,
        "community.lam": args.lam, "loop.num_seeds": args.seeds, "loop.num_worlds": args.worlds,
        "loop.steps": args.steps, "loop.eval_every": args.eval_every, "loop.eval_episodes": args.eval_episodes,
        "loop.checkpoint_every": args.steps}), jax.device_count())


def run_solution(args, train: Callable, rows: list[dict] | None = None) -> list[dict]:
    """Time to solution: train one arm of `seeds` seeds in one program with periodic greedy
    evaluations, then read from its curve when the mean greedy success reached `target`
    (`solution_point`). The wall clock includes compilation and the evaluations themselves, so
    it depends on --eval-every and --eval-episodes. `train` is the trainer measured
    (`driver.train`, given by the caller: the driver stands beside the benchmarks, not below)."""
    if args.arm not in ARMS:
        raise ValueError(f"arm={args.arm!r} is invalid: allowed one of {sorted(ARMS)}")
    if not 0.0 < args.target <= 1.0:
        raise ValueError(f"target={args.target} is invalid: allowed a success rate in (0, 1]")
    run = bench_run(args.arm, args)
    where = tempfile.mkdtemp(prefix="commq-solution-")  # this command's own folder, removed after
    try:
        t0 = time.perf_counter()
        train(run, os.path.join(where, "run"), progress=False)
        total = time.perf_counter() - t0
        point = solution_point(read_metrics(os.path.join(where, "run", CURVE_FILE)), args.target)
        with open(os.path.join(where, "run", SUMMARY_FILE)) as f:
            startup = json.load(f).get("startup", {})
    finally:
        shutil.rmtree(where, ignore_errors=True)
    row = {"what": f"time to solution {args.arm}", "layout": run.scenario.mjx_layout,
           "contact_mode": run.scenario.contact_mode, "batch": args.worlds, "robots": args.robots,
           "communities": args.communities, "lam": args.lam, "seeds": args.seeds, "steps": args.steps,
           "eval_every": args.eval_every, "eval_episodes": args.eval_episodes, "target": args.target,
           # not a steady-state rate: the whole run, compilation and greedy evaluations included
           "decisions_per_s": float("nan"), "compile_s": startup.get("compile_chunk_s", float("nan")),
           "launch_to_first_step_s": startup.get("launch_to_first_step_s", float("nan")),
           "decisions_per_s_incl_compile_eval": args.seeds * args.worlds * args.robots * args.steps / total,
           "wall_s_total": total, **point}
    hit = point["at_step"] is not None
    print(f"{row['what']}: {args.robots} robots / {args.communities} communities / lambda {args.lam}, "
          f"{args.seeds} seeds x {args.worlds} worlds: " + (
              f"{point['reached']} (mean success {point['success_there']:.2f}) at step {point['at_step']}, "
              f"{point['wall_s_to_solution']:.1f} s after launch" if hit else "no solution reached")
          + (f" (first at >= {args.target} at step {point['first_touch_step']}, {point['first_touch_wall_s']:.1f} s)"
             if point["first_touch_step"] is not None and point["first_touch_step"] != point["at_step"] else "")
          + f"; plateau {point['plateau_success']:.2f}; whole run {total:.1f} s; launch -> first training step "
          f"{row['launch_to_first_step_s']:.1f} s, of it compiling the chunk {row['compile_s']:.1f} s", flush=True)
    if rows is not None:
        rows.append(row)
    return [row]
