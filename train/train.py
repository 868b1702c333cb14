"""Batched training: `python -m train.train --help` lists every option.

The jitted chunk (rollout + update in one lax.scan) is built once; this file is the Python outer
loop around it: progress bar, metrics.jsonl (one row per chunk), checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time

import jax
import numpy as np
from tqdm import tqdm

import commq_mjx
from commq_mjx import training
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.experiment import RESUMABLE, TrainArgs, args_from_dict, build, differing_options

METRICS_FILE = "metrics.jsonl"


class RunError(RuntimeError):
    """A run cannot start: the message says why and what to pass."""


def code_version() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=os.path.dirname(os.path.abspath(__file__)), timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"commq_mjx {commq_mjx.__version__}" + (f" ({sha})" if sha else "")


def _meta(args: TrainArgs, env, metrics: dict) -> dict:
    return {
        "format": 1,
        "code_version": code_version(),
        "agent": args.agent,
        "train_args": training.config_dict(args),
        "scenario": training.config_dict(env.scenario),
        "community": training.config_dict(env.community),
        "control": training.config_dict(env.control),
        "learner": training.config_dict(args.learner_config()),
        "num_states": env.num_states,
        "num_actions": env.num_actions,
        "devices": [str(d) for d in jax.devices()],
        "metrics": metrics,
    }


def _check_resume(args: TrainArgs, stored: dict) -> None:
    diff = differing_options(stored, args, ignore=RESUMABLE)
    if diff:
        detail = ", ".join(f"{k}: checkpoint {old!r} vs now {new!r}" for k, old, new in diff)
        raise RunError(f"--resume with options that differ from the run's: {detail}")


def _prepare_dir(args: TrainArgs) -> None:
    d = args.run_dir
    exists = os.path.isdir(d) and bool(os.listdir(d))
    if args.resume:
        if not os.path.isdir(os.path.join(d, "latest")):
            raise RunError(f"--resume: no run to resume at {d!r}")
    elif exists:
        if not args.overwrite:
            raise RunError(f"run directory {d!r} already exists: pass --resume to continue it or "
                           f"--overwrite to replace it")
        shutil.rmtree(d)


def _trim_metrics(path: str, upto: int) -> None:
    """On resume, drop rows logged after the checkpoint (they will be produced again)."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows if r["train/env_steps"] <= upto))


def train(args: TrainArgs) -> dict:
    """Runs (or resumes) a training run; returns the last chunk's metrics."""
    _prepare_dir(args)
    env, agent = build(args)
    if args.agent.startswith("dqn"):
        what = f"observation of {env.observation_size} features"
    else:
        sizes = " x ".join(map(str, env.discretizer.sizes(env.community.aware)))
        what = f"{env.num_states} tabular states ({sizes})"
    print(f"{args.agent}: {what} x {env.num_actions} actions, {args.num_worlds} worlds x "
          f"{args.num_robots} robots on {jax.device_count()} device(s)", file=sys.stderr)
    mesh = training.world_mesh(args.num_worlds)
    carry = training.init_carry(env, agent, args.num_worlds, jax.random.PRNGKey(args.seed))
    ckpt = RunCheckpoints(args.run_dir, keep=args.keep, create=True)
    metrics_path = os.path.join(args.run_dir, METRICS_FILE)
    if args.resume:
        _check_resume(args, ckpt.read_meta()["train_args"])
        packed, meta = ckpt.restore(training.pack(carry))
        carry = training.unpack(packed, carry)
        _trim_metrics(metrics_path, int(meta["step"]))
    carry = training.shard_carry(carry, mesh)
    chunk = jax.jit(training.make_chunk(env, agent, args.num_worlds, args.chunk), donate_argnums=0)

    start = int(carry.env_steps)
    last: dict = {}
    # ---- Python outer loop (not jitted): logging, progress bar, checkpoints.
    bar = tqdm(total=args.steps, initial=start, disable=not args.progress, unit="step", dynamic_ncols=True)
    t0, done_before = time.perf_counter(), start
    with open(metrics_path, "a") as log:
        while int(carry.env_steps) < args.steps:
            carry, m = chunk(carry)
            steps = int(carry.env_steps)
            last = {k: float(v) for k, v in jax.device_get(m).items()}
            last["train/env_steps"] = steps
            last["train/robot_transitions"] = steps * args.num_worlds * args.num_robots
            log.write(json.dumps({k: (None if isinstance(v, float) and np.isnan(v) else v)
                                  for k, v in last.items()}) + "\n")
            log.flush()
            rate = (steps - done_before) / max(time.perf_counter() - t0, 1e-9)
            bar.update(args.chunk)
            bar.set_postfix({"steps/s": f"{rate:.0f}", "reward": f"{last['train/mean_reward']:.3f}",
                             "episodes": int(last["train/episodes"]),
                             "eps": f"{last['train/epsilon']:.2f}"}, refresh=False)
            if steps % args.checkpoint_every == 0 or steps >= args.steps:
                host = training.to_host(training.pack(carry))
                ckpt.save(steps, host, _meta(args, env, last), score=last["train/mean_reward"])
    bar.close()
    ckpt.close()
    return last


def main(argv=None) -> int:
    try:
        args = TrainArgs.from_cli(argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.distributed:
        jax.distributed.initialize()  # coordinator, process count and id from flags or the environment
    try:
        last = train(args)
    except (RunError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"run_dir": args.run_dir, **{k: last[k] for k in sorted(last)
                                                   if k.startswith(("train/", "env/formation", "env/conf"))}},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
