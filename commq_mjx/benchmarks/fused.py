"""`bench fused`: a learner family's arms at one setting trained one after another, each alone,
then as lanes of one program (`driver.train_arms`); the wall clock of each way, launch to the
first training step (the second arm alone starts from the compile cache the first filled) and
where each arm's greedy curve is solved."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from typing import Callable, Optional

from commq_mjx.benchmarks.solution import bench_run, solution_point
from commq_mjx.experiment.arms import ARMS
from commq_mjx.runs import CURVE_FILE, SUMMARY_FILE, read_metrics


@dataclasses.dataclass(frozen=True)
class FusedBench:
    """Arms trained alone and fused: wall clock and time to solution of each way."""

    arms: tuple[str, ...] = ("pqn-system", "pqn-fair-baseline-system")
    """Arms of `commq_mjx.experiment.arms.ARMS` that fuse (`driver.fusable`: they differ in
    `driver.FUSED_FIELDS` alone)."""
    robots: int = 40
    """Robots per world."""
    communities: int = 5
    """Communities."""
    lam: float = 0.6
    """community.lam."""
    seeds: int = 10
    """Seeds per arm."""
    worlds: int = 512
    """Worlds per seed."""
    steps: int = 6000
    """Training steps (default: the PQN family's budget)."""
    eval_every: int = 250
    """Steps between greedy evaluations."""
    eval_episodes: int = 8
    """Greedy episodes per evaluation."""
    target: float = 0.95
    """The mean greedy success that counts as a solution."""
    ways: tuple[str, ...] = ("alone", "fused")
    """Which ways to train: 'alone' (each arm its own program, one after another), 'fused' (one program)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def run_fused(args, train_arms: Callable, rows: list[dict] | None = None) -> list[dict]:
    """Trains `args.arms` each alone and then fused (`args.ways`), in a folder of this command's
    own, removed after; one row per arm and way, appended to `rows` as each is measured.
    `train_arms` is the trainer measured."""
    for a in args.arms:
        if a not in ARMS:
            raise ValueError(f"arms={a!r} is invalid: allowed arms of {sorted(ARMS)}")
    for w in args.ways:
        if w not in ("alone", "fused"):
            raise ValueError(f"ways={w!r} is invalid: allowed 'alone', 'fused'")
    runs = [bench_run(a, args) for a in args.arms]
    where = tempfile.mkdtemp(prefix="commq-fused-")
    rows = [] if rows is None else rows
    try:
        for way in args.ways:
            groups = [[i] for i in range(len(runs))] if way == "alone" else [list(range(len(runs)))]
            for g in groups:
                dirs = [os.path.join(where, way, args.arms[i]) for i in g]
                t0 = time.perf_counter()
                train_arms([runs[i] for i in g], dirs, progress=False, launched=t0)
                total = time.perf_counter() - t0
                rate = len(g) * args.seeds * args.worlds * args.robots * args.steps / total  # the whole program's
                for i, d in zip(g, dirs):
                    with open(os.path.join(d, SUMMARY_FILE)) as f:
                        startup = json.load(f).get("startup", {})
                    point = solution_point(read_metrics(os.path.join(d, CURVE_FILE)), args.target)
                    rows.append({"what": f"{way} {args.arms[i]}", "way": way, "arm": args.arms[i],
                                 "program_arms": len(g), "layout": runs[i].scenario.mjx_layout,
                                 "contact_mode": runs[i].scenario.contact_mode, "batch": args.worlds,
                                 "robots": args.robots, "seeds": args.seeds, "steps": args.steps,
                                 "decisions_per_s": rate,
                                 "compile_s": startup.get("compile_chunk_s", float("nan")),
                                 "launch_to_first_step_s": startup.get("launch_to_first_step_s", float("nan")),
                                 "program_wall_s": total, **point})
                    r = rows[-1]
                    print(f"{r['what']} ({len(g)} arm(s) in the program): whole program {total:.1f} s, launch -> "
                          f"first step {r['launch_to_first_step_s']:.1f} s (compile {r['compile_s']:.1f} s); "
                          f"plateau {r['plateau_success']:.3f}; solved: {r['reached']} at step {r['at_step']}",
                          flush=True)
    finally:
        shutil.rmtree(where, ignore_errors=True)
    return rows
