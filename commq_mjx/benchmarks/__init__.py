"""Benchmarks (not tests): what `python -m bench env|train|control|scaling|solution|worlds` measures.

Robot-decisions/s = worlds x robots x steps / wall time of a jitted `lax.scan` of vmapped steps,
timed after a warm-up call (compile time reported apart); the median of `repeats` runs.
`train` times the whole training chunk (act, env step, update, resets) and the same chunk with
the update removed; their ratio gives the update's share of a training step. `control` times
the env step with the safety filter and the formation term on and off; the filter's cost is
1 - t(off) / t(on). Each benchmark's parameters are one frozen dataclass below (the bench
command line is generated from them); `run(params)` measures and returns the rows.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from typing import Callable

import jax

from commq_mjx.benchmarks.control_cost import ControlBench, run_control
from commq_mjx.benchmarks.env_step import EnvBench, run_env
from commq_mjx.benchmarks.fused import FusedBench, run_fused
from commq_mjx.benchmarks.scaling import ScalingBench, run_scaling
from commq_mjx.benchmarks.solution import SolutionBench, run_solution, solution_point
from commq_mjx.benchmarks.timing import device_name
from commq_mjx.benchmarks.train_step import TrainBench, bench_train
from commq_mjx.benchmarks.worlds import WorldsBench, run_worlds

# One line per benchmark: its subcommand, its parameters (the command line is generated from
# them) and what measures them; a measure takes the parameters, and `train` where it asks for it.
BENCHMARKS = {
    "env": (EnvBench, run_env),
    "train": (TrainBench, bench_train),
    "control": (ControlBench, run_control),
    "scaling": (ScalingBench, run_scaling),
    "solution": (SolutionBench, run_solution),
    "worlds": (WorldsBench, run_worlds),
    "fused": (FusedBench, run_fused),
}
NEEDS_TRAINER = (SolutionBench, WorldsBench)  # measured by training through the trainer the caller gives
NEEDS_ARMS_TRAINER = (FusedBench,)  # likewise, through its trainer of several arms
POSITIVE = ("batch", "robots_total", "steps", "repeats", "worlds_per_device", "devices", "seeds", "worlds",
            "eval_episodes", "eval_every")


def _check_out(path: str) -> None:
    """Refuses an --out the result could not be written to, before any work and creating nothing."""
    parent = os.path.dirname(os.path.abspath(path))
    if not (os.path.isdir(parent) and os.access(parent, os.W_OK)) or os.path.isdir(path) or (
            os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ValueError(f"out={path!r} is invalid: allowed a file path in an existing, writable folder")


def run(params, train: Callable | None = None, rows: list[dict] | None = None,
        train_arms: Callable | None = None) -> dict:
    """Runs the benchmark `params` (the parameters of one of `BENCHMARKS`) and returns its result:
    the rows, with the device, versions and date. `train`: the trainer a SolutionBench measures;
    `train_arms`: the trainer of several arms a FusedBench measures. `rows`: a list the rows are
    appended to as each is measured, which the caller keeps when the benchmark is interrupted
    (`result`)."""
    for f in dataclasses.fields(params):
        if getattr(params, f.name) == ():  # a list option given without values
            raise ValueError(f"{f.name}=() is invalid: allowed one or more values")
    for name in POSITIVE:
        values = getattr(params, name, None)
        values = values if isinstance(values, tuple) else [values] if values is not None else []
        for v in values:
            if v < 1:
                raise ValueError(f"{name}={v} is invalid: allowed integers >= 1")
    if params.out:
        _check_out(params.out)
    measure = {cls: fn for cls, fn in BENCHMARKS.values()}[type(params)]
    if isinstance(params, NEEDS_TRAINER):
        if train is None:
            raise ValueError(f"{type(params).__name__} needs the trainer it measures (train=driver.train)")
        rows = measure(params, train, rows=rows)
    elif isinstance(params, NEEDS_ARMS_TRAINER):
        if train_arms is None:
            raise ValueError(f"{type(params).__name__} needs the trainer it measures (train_arms=driver.train_arms)")
        rows = measure(params, train_arms, rows=rows)
    else:
        rows = measure(params, rows=rows)
    return result(rows)


def result(rows: list[dict], partial: str | None = None) -> dict:
    """The rows with the device, versions and date; `partial`: why some rows are missing."""
    out = {"device": device_name(), "jax": jax.__version__, "python": platform.python_version(),
           "date": time.strftime("%Y-%m-%d"), "rows": rows}
    if partial:
        out["partial"] = partial
    return out


def print_table(result: dict) -> None:
    print(f"\ndevice {result['device']}  jax {result['jax']}  {result['date']}")
    print("| what | layout | contacts | filter | pairs | B | N | M robot-decisions/s | compile s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['what']} | {r['layout']} | {r['contact_mode']} | {r.get('filter', '-')} | "
              f"{r.get('neighbors', '-')} | {r['batch']} | {r['robots']} | {r['decisions_per_s'] / 1e6:.3f} | "
              f"{r['compile_s']:.1f} |")
