"""Batched training: `python -m train.train --help` (or `commq-train --help`) lists every option.

Every option is a field of the run config (`commq_mjx.config.RunConfig`), nested flags such as
`--community.collision-penalty 2` or `--control.safety-filter`, with short aliases for the
common ones (`--agent`, `--num-robots`, `--num-worlds`, `--steps`, `--lam`, `--seed`, ...).
`--config FILE` loads a YAML or TOML run config (flags override it); `--print-config` prints the
resolved config and exits; `--resume` continues a run from its own stored config.

The jitted chunk (rollout + update in one lax.scan over seeds x worlds) is built once; this file
is the Python outer loop around it: progress bar, metrics.jsonl, TensorBoard, checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time

LAUNCH = time.perf_counter()  # as early as this module is imported: "launch" in the start-up timings
from typing import Annotated, Literal, Optional

import tyro

from commq_mjx import cli, layout
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import (AGENT_ALIASES, RESUMABLE, RunConfig, differing, dump_yaml, identity, load_file, resolve,
                              validate)
from commq_mjx.runs import (CONFIG_FILE, CURVE_FILE, FORMAT, METRICS_FILE, RunDir, RunError, plan_run_dir,
                            stored_run, trim_metrics)

AGENTS = Literal[tuple(AGENT_ALIASES)]  # type: ignore[valid-type]


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train a community-aware (or independent baseline) Q-learner on batched MJX worlds."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    agent: Optional[AGENTS] = None
    """Short for a learner and the state it sees: 'community' (tabular, community state and
    reward), 'baseline' (tabular independent Q-learning), 'dqn' / 'dqn-baseline' (a deep
    Q-network with / without the community part). Default: --learner.name and --learner.state."""
    out: Optional[str] = None
    """Run directory; default checkpoints/<agent>-<scenario>-n<N>-k<K>-s<seed>."""
    resume: bool = False
    """Continue the run in `out` from its latest checkpoint, with its stored config (flags may
    change only loop.steps, loop.checkpoint_every and loop.keep)."""
    overwrite: bool = False
    """Replace an existing run directory at `out` (swapped in once the new run has saved)."""
    config: Optional[str] = None
    """A YAML or TOML run config to start from; flags override its values."""
    print_config: bool = False
    """Print the resolved run config (YAML) and exit without training."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = True
    """Write TensorBoard events to RUN_DIR/tb/ beside metrics.jsonl."""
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


def code_version() -> str:
    import commq_mjx

    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=os.path.dirname(os.path.abspath(__file__)), timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"commq_mjx {commq_mjx.__version__}" + (f" ({sha})" if sha else "")


def default_run_dir(run: RunConfig) -> str:
    name = run.run_name
    if run.loop.num_seeds > 1:
        name += f"-{run.loop.seed + run.loop.num_seeds - 1}"
    return os.path.join("checkpoints", name)


def episode_line(run: RunConfig, env) -> str:
    """The time limit in use, and where it comes from."""
    s = run.scenario
    how = (f"derived: {s.time_limit_factor:g} x {layout.longest_travel(s):.1f} m longest travel at {s.max_speed:g} m/s"
           if s.episode_steps is None else "scenario.episode_steps")
    return f"episode limit {env.episode_steps} decisions = {env.episode_steps * s.decision_dt:.1f} s ({how})"


def _meta(run: RunConfig, env, agent, metrics: list[dict]) -> dict:
    import jax

    return {
        "format": FORMAT, "code_version": code_version(), "agent": run.learner.agent, "run": identity(run),
        "episode_steps": env.episode_steps,
        "num_seeds": run.loop.num_seeds, "num_states": env.num_states, "num_actions": env.num_actions,
        "observation_size": env.observation_size, "learner": agent.describe,
        "devices": [str(d) for d in jax.devices()], "metrics": metrics,
    }


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


CURVE_KEYS = ("success_rate", "robot_arrival_rate", "collision_events", "formation_error", "individual_return",
              "path_efficiency", "conflict_events")


class _GreedyCurve:
    """Greedy evaluations of every seed on the same held-out layouts, every `eval_every` steps
    (and before the first step): one row per (step, seed) in curve.jsonl."""

    def __init__(self, env, agent, run: RunConfig, path: str, started: float):
        import jax

        from commq_mjx import evaluation

        self.loop, self.path, self.env, self.started = run.loop, path, env, started
        self.on = run.loop.eval_every > 0
        if self.on:
            self.rollout = evaluation.make_rollout(env, agent, run.loop.eval_episodes, trajectories=False)
            self.key = jax.random.PRNGKey(run.loop.eval_layout_seed)

    def due(self, steps: int) -> bool:
        return self.on and steps % self.loop.eval_every == 0

    def __call__(self, agent_states, steps: int, seeds: list[int]) -> list[dict]:
        from commq_mjx import evaluation

        _, traj, final = self.rollout(agent_states, self.key)
        wall = time.perf_counter() - self.started  # since train() began, compilation included
        rows = []
        with open(self.path, "a") as f:
            for seed, summary in zip(seeds, evaluation.summarize_seeds(self.env, traj, final)):
                row = {"train/env_steps": steps, "seed": seed, **{f"eval/{k}": summary[k] for k in CURVE_KEYS},
                       "time/wall_s": wall}
                f.write(json.dumps({a: _finite(b) for a, b in row.items()}) + "\n")
                rows.append(row)
        return rows


class _TensorBoard:
    """One event file per seed under RUN_DIR/tb/ (tensorboardX), written at each chunk."""

    def __init__(self, run_dir: str, seeds: list[int], on: bool):
        self.writers = {}
        if on:
            from tensorboardX import SummaryWriter

            for s in seeds:
                self.writers[s] = SummaryWriter(os.path.join(run_dir, "tb", f"seed{s}"))

    def write(self, seed: int, row: dict, step: int) -> None:
        w = self.writers.get(seed)
        if w is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and k != "seed" and math.isfinite(v):
                    w.add_scalar(k, v, step)

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


def train(run: RunConfig, out: str | None = None, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, tensorboard: bool = False) -> list[dict]:
    """Runs (or resumes) a training run of `run.loop.num_seeds` seeds in one program; returns,
    per seed, the last chunk's metrics with the episode statistics of the last chunk that
    finished episodes. Every check runs before anything is written."""
    import jax
    from tqdm import tqdm

    from commq_mjx import training
    from commq_mjx.checkpoint import RunCheckpoints, write_text_atomic

    started = time.perf_counter()
    run = resolve(validate(run, jax.device_count()))
    run_dir = out or default_run_dir(run)
    if jax.process_index() == 0:
        plan_run_dir(run_dir, resume, overwrite)
    if resume:
        stored, _ = stored_run(run_dir)
        diff = differing(identity(stored), run, ignore=RESUMABLE)
        if diff:
            detail = ", ".join(f"{k}: run {a!r} vs now {b!r}" for k, a, b in diff)
            raise RunError(f"--resume with options that differ from the run's: {detail}")
    loop = run.loop
    seeds = [loop.seed + k for k in range(loop.num_seeds)]
    env, agent = training.build(run)
    print(f"{run.learner.agent}: {env.describe()}\n  {agent.describe}; {loop.num_seeds} seed(s) x "
          f"{loop.num_worlds} worlds x {env.num_robots} robots on {jax.device_count()} device(s)\n"
          f"  {episode_line(run, env)}; gamma {run.learner.gamma:g}; epsilon {run.learner.eps_start:g} -> "
          f"{run.learner.eps_end:g} over {run.learner.eps_decay_steps} steps", file=sys.stderr)
    mesh = training.make_mesh(loop.num_seeds, loop.num_worlds)
    carry = training.init_carry(env, agent, loop.num_worlds, training.seed_keys(loop.seed, loop.num_seeds))

    # In a multi-host run every process computes; process 0 alone writes the run directory.
    primary = jax.process_index() == 0
    where = RunDir(run_dir, replace=overwrite) if primary else None
    ckpt = tb = None
    try:
        out_dir = where.path if primary else run_dir
        if resume:
            with RunCheckpoints(out_dir, create=False) as reader:
                packed, meta = reader.restore(training.pack(env, carry))
            carry = training.unpack(env, packed, carry)
        if primary:
            ckpt = RunCheckpoints(where.path, keep=loop.keep, create=True)
        metrics_path = os.path.join(out_dir, METRICS_FILE) if primary else os.devnull
        curve = _GreedyCurve(env, agent, run, os.path.join(out_dir, CURVE_FILE) if primary else os.devnull, started)
        if resume and primary:
            for path in (metrics_path, curve.path):
                trim_metrics(path, int(meta["step"]))
        if primary:
            write_text_atomic(os.path.join(where.path, CONFIG_FILE), dump_yaml(run))
        carry = training.shard_carry(carry, mesh)
        print("compiling the training chunk (once per run)...", file=sys.stderr, end="", flush=True)
        t0 = time.perf_counter()
        step_fn = training.compile_chunk(training.make_chunk(env, agent, loop.num_worlds, loop.chunk), carry, mesh)
        print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        tb = _TensorBoard(out_dir, seeds, tensorboard and primary)

        start = training.step_count(carry)
        if start == 0 and curve.due(0):
            for row in curve(carry.agent, 0, seeds):
                tb.write(row["seed"], row, 0)
        last: list[dict] = [{} for _ in seeds]
        finished: list[dict] = [{} for _ in seeds]  # the last chunk that finished episodes
        # ---- Python outer loop (not jitted): logging, progress bar, checkpoints.
        bar = tqdm(total=loop.steps, initial=start, disable=not progress, unit="step", dynamic_ncols=True)
        t0, done_before = time.perf_counter(), start
        with open(metrics_path, "a") as log:
            steps = start
            while steps < loop.steps:
                carry, m = step_fn(carry)
                steps = training.step_count(carry)
                if steps == start + loop.chunk:
                    print(f"first training chunk done {time.perf_counter() - LAUNCH:.1f} s after launch",
                          file=sys.stderr)
                host = training.to_host(m)
                for k, seed in enumerate(seeds):
                    row = {"train/env_steps": steps, "seed": seed,
                           "train/robot_transitions": steps * loop.num_worlds * env.num_robots}
                    row.update({name: float(v[k]) for name, v in host.items()})
                    last[k] = row
                    if row["train/episodes"] > 0:
                        finished[k] = row
                    log.write(json.dumps({a: _finite(b) for a, b in row.items()}) + "\n")
                    tb.write(seed, row, steps)
                log.flush()
                if curve.due(steps):
                    for row in curve(carry.agent, steps, seeds):
                        tb.write(row["seed"], row, steps)
                rate = (steps - done_before) / max(time.perf_counter() - t0, 1e-9)
                bar.update(loop.chunk)
                bar.set_postfix({"steps/s": f"{rate:.0f}", "reward": f"{last[0]['train/mean_reward']:.3f}",
                                 "eps": f"{last[0]['train/epsilon']:.2f}"}, refresh=False)
                if steps % loop.checkpoint_every == 0 or steps >= loop.steps:
                    score = sum(r["train/mean_reward"] for r in last) / len(last)
                    rows = [{a: _finite(b) for a, b in r.items()} for r in last]
                    state = training.to_host(training.pack(env, carry))  # every process gathers
                    if not primary:
                        continue
                    ckpt.save(steps, state, _meta(run, env, agent, rows), score=score)
                    if where.replacing:  # the new run has a checkpoint: swap it in for the old one
                        ckpt.close()
                        where.commit()
                        ckpt = RunCheckpoints(where.path, keep=loop.keep, create=True)
                        curve.path = os.path.join(where.path, CURVE_FILE)  # open files moved with it
        bar.close()
    except BaseException:
        if where is not None:
            where.abandon()
        raise
    finally:
        if ckpt is not None:
            ckpt.close()
        if tb is not None:
            tb.close()
    out_rows = []
    for row, fin in zip(last, finished):
        row = dict(row)
        for key in ("train/episode_return", "train/success_rate", "train/episode_length"):
            row[key] = fin.get(key)
        row["train/last_finished_at"] = fin.get("train/env_steps")
        out_rows.append(row)
    return out_rows


def _parse(argv: list[str]) -> TrainArgs:
    where, _ = cli.parse(_Where, argv, known_only=True)
    base = RunConfig()
    if where.config:
        if where.resume:
            raise cli.UsageError("config is invalid with --resume: a resumed run keeps its own config "
                                 "(pass the options it may change as flags)")
        base = load_file(where.config)
    if where.resume:
        out = where.out or default_run_dir(cli.parse(TrainArgs, argv).run)
        base, _ = stored_run(out)
    args = cli.parse(TrainArgs, argv, default=TrainArgs(run=base))
    return dataclasses.replace(args, run=validate(cli.apply_agent_alias(args.run, args.agent, argv)))


def _main(argv) -> int:
    args = _parse(list(sys.argv[1:] if argv is None else argv))
    if args.print_config:
        print(dump_yaml(args.run), end="")
        return 0
    if args.distributed:
        import jax

        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU devices across processes
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        jax.config.update("jax_default_device", jax.local_devices()[0])  # constants stay process-local
    rows = train(args.run, args.out, resume=args.resume, overwrite=args.overwrite, progress=args.progress,
                 tensorboard=args.tensorboard)
    keep = ("train/", "env/formation", "env/conf", "env/collision", "seed")
    summary = [{k: _finite(r[k]) for k in sorted(r) if k.startswith(keep)} for r in rows]
    print(json.dumps({"run_dir": args.out or default_run_dir(args.run),
                      "seeds": summary if len(summary) > 1 else summary[0]}, indent=1))
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
