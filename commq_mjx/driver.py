"""The training driver: the Python outer loop around the jitted chunk (`training.make_chunk`).

`train(run, out)` runs or resumes a run of `run.loop.num_seeds` seeds in one program: it checks
everything before writing, opens the run directory (`runs.RunDir`), restores a resumed run,
compiles the chunk once, then loops chunk by chunk writing metrics.jsonl, curve.jsonl (greedy
evaluations on held-out layouts), TensorBoard events and checkpoints, with a progress bar; the
closing summary.json says per seed what the run reached. `train/` is its command line, and
`eval.compare` and the time-to-solution benchmark call it directly.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import sys
import time

import jax
import jax.numpy as jnp
from tqdm import tqdm

from commq_mjx import cli, devices, evaluation, interrupts, layout
from commq_mjx import metrics as M
from commq_mjx.checkpoint import CheckpointError, DamagedCheckpoint, RunCheckpoints, write_text_atomic
from commq_mjx.commands import suggest
from commq_mjx.config import RESUMABLE, RunConfig, differing, dump_yaml, identity, resolve, validate
from commq_mjx.run_summary import read_summary, summary, summary_table, write_summary  # noqa: F401  (driver.*)
from commq_mjx.runs import (
    CONFIG_FILE,
    CURVE_FILE,
    FORMAT,
    METRICS_FILE,
    RunDir,
    RunError,
    RunLock,
    check_config_file,
    clear_stale_staging,
    default_run_dir,
    is_run_dir,
    plan_run_dir,
    read_metrics,
    stored_run,
    trim_metrics,
)
from commq_mjx.version import code_version

IMPORTED = time.perf_counter()  # "launch" in the start-up timings when the caller gives none
# commq_mjx.training (brax, MuJoCo, MJX: 5-7 s of import on the 2-core CPU) and tensorboardX (1.2 s)
# are imported where a run needs them, so that the commands' --help and bad-input errors do not wait.


def init_distributed(coordinator: str | None, num_processes: int | None, process_id: int | None) -> None:
    """One process per host of a multi-host run; None: found by JAX (SLURM, Open MPI, ...)."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU devices across processes
    jax.distributed.initialize(coordinator, num_processes, process_id)
    jax.config.update("jax_default_device", jax.local_devices()[0])  # constants stay process-local


def is_primary() -> bool:
    """Process 0 alone writes the run directory and prints the closing summary."""
    return jax.process_index() == 0


def episode_line(run: RunConfig, env) -> str:
    """The time limit in use, and where it comes from."""
    s = run.scenario
    how = (f"derived: {s.time_limit_factor:g} x {layout.longest_travel(s):.1f} m longest travel at {s.max_speed:g} m/s"
           if s.episode_steps is None else "scenario.episode_steps")
    return f"episode limit {env.episode_steps} decisions = {env.episode_steps * s.decision_dt:.1f} s ({how})"


def learning_line(run: RunConfig, agent) -> str:
    """How the learner explores and how often it learns."""
    le, t = run.learner, run.loop.rollout_steps
    if not agent.learns:
        return "a fixed policy (nothing learned)"
    how = (f"epsilon {le.eps_start:g} -> {le.eps_end:g} over {le.eps_decay_steps} steps"
           if agent.exploration == "epsilon-greedy" else f"exploring by {agent.exploration}")
    every = "an update every step" if t == 1 else f"an update every rollout of {t} steps"
    return f"{how}; {every}"


def _meta(run: RunConfig, env, agent, metrics: list[dict]) -> dict:
    return {
        "format": FORMAT, "code_version": code_version(), "agent": run.learner.agent, "run": identity(run),
        "episode_steps": env.episode_steps,
        "num_seeds": run.loop.num_seeds, "num_states": env.num_states, "num_actions": env.num_actions,
        "observation_size": env.observation_size, "learner": agent.describe,
        "devices": [str(d) for d in jax.devices()], "metrics": metrics,
    }


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _json_line(row: dict) -> str:
    return json.dumps({a: _finite(b) for a, b in row.items()}) + "\n"


class _GreedyCurve:
    """Greedy evaluations of every seed on the same held-out layouts, every `eval_every` steps,
    before the first step and at the last: one row per (step, seed) in curve.jsonl."""

    def __init__(self, env, agent, run: RunConfig, path: str, started: float, launched: float):
        self.loop, self.path, self.env, self.started, self.launched = run.loop, path, env, started, launched
        self.on = run.loop.eval_every > 0
        if self.on:
            self.rollout = evaluation.make_rollout(env, agent, run.loop.eval_episodes, trajectories=False)
            self.key = jax.random.PRNGKey(run.loop.eval_layout_seed)

    def due(self, steps: int) -> bool:
        # the last step too: a run shorter than eval_every would end on the untrained policy's score
        return self.on and (steps % self.loop.eval_every == 0 or steps >= self.loop.steps)

    def __call__(self, agent_states, steps: int, seeds: list[int]) -> list[dict]:
        _, traj, final = cli.call_interruptibly(self.rollout, agent_states, self.key)
        now = time.perf_counter()
        wall, since_launch = now - self.started, now - self.launched  # compilation included
        rows = []
        with open(self.path, "a") as f:
            for seed, one in zip(seeds, evaluation.summarize_seeds(self.env, traj, final)):
                row = {"train/env_steps": steps, "seed": seed, **{f"eval/{k}": one[k] for k in M.names("curve")},
                       "time/wall_s": wall, "time/since_launch_s": since_launch}
                f.write(_json_line(row))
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
          progress: bool = True, tensorboard: bool = False, launched: float | None = None) -> list[dict]:
    """Runs (or resumes) a training run of `run.loop.num_seeds` seeds in one program; returns,
    per seed, the last chunk's metrics with the episode statistics of the last chunk that
    finished episodes. Every check runs before anything is written. Ctrl-C (or SIGTERM) raises
    `cli.Interrupted`, whose line says what was kept and how to continue. `launched`: the
    process's start (perf_counter), for the start-up timings printed."""
    started = time.perf_counter()
    asked = validate(run, jax.device_count(), devices.memory())  # as given: what it derives from loop.steps unset
    run = resolve(asked)
    run_dir = out or default_run_dir(run)
    if is_primary():
        plan_run_dir(run_dir, resume, overwrite, asked)
    reached = _resumable_step(run, run_dir) if resume else None
    trainer = _Trainer(run, run_dir, reached, replacing=overwrite and is_run_dir(run_dir), started=started,
                       launched=IMPORTED if launched is None else launched)
    # Ctrl-C anywhere from here on gives the one line of what was kept: the clean-up runs with
    # stop signals deferred, so that no signal, however timed, leaves half a run folder behind.
    try:
        with cli.interruptible():
            try:
                if trainer.primary:
                    _lock(trainer, asked, resume, overwrite)
                trainer.prepare()
                trainer.start(tensorboard)
                try:
                    trainer.loop(progress)
                except (CheckpointError, OSError) as e:  # a full disk, a folder gone read-only: what is kept
                    raise RunError(f"{e}; {trainer.stopped_line('stopped')}") from e
            except KeyboardInterrupt:
                raise cli.Interrupted(trainer.stopped_line(f"interrupted ({cli.interruption()})")) from None
            finally:
                with interrupts.deferred():
                    trainer.stop()
            if trainer.primary:
                write_summary(run_dir, run, trainer.startup, trainer.ended)
    finally:
        with interrupts.deferred():
            if trainer.lock is not None:
                trainer.lock.release()
    return trainer.result()


def _lock(trainer: "_Trainer", run: RunConfig, resume: bool, overwrite: bool) -> None:
    """Takes the run directory's lock for the whole run (train() releases it); the checks are
    made again once it is held, since another command may have written there after they were
    first made."""
    run_dir, reached = trainer.run_dir, trainer.reached
    with interrupts.deferred():  # held and known to train(), or neither: a signal here cannot lose it
        trainer.lock = RunLock(run_dir).acquire()
    cli.check_interrupt()
    plan_run_dir(run_dir, resume, overwrite, run, locked=True)
    clear_stale_staging(run_dir)  # under the lock: no live command is writing them
    if resume and int(stored_run(run_dir)[1]["step"]) != reached:
        raise RunError(f"the run in {run_dir!r} went on from step {reached} while this command started: run it "
                       f"again")


def _resumable_step(run: RunConfig, run_dir: str) -> int:
    """The step the run in `run_dir` has reached, once `run` may continue it."""
    stored, meta = stored_run(run_dir)
    diff = differing(identity(stored), run, ignore=RESUMABLE)
    if diff:
        detail = ", ".join(f"{k}: run {a!r} vs now {b!r}" for k, a, b in diff)
        raise RunError(f"--resume with options that differ from the run's: {detail}")
    check_config_file(run_dir, meta)
    reached = int(meta["step"])
    _verify(run_dir, reached)
    if run.loop.steps < reached:
        raise RunError(f"loop.steps={run.loop.steps} is invalid with --resume: allowed >= {reached}, the step the "
                       f"run in {run_dir!r} has reached (its own loop.steps is {stored.loop.steps})")
    return reached


def _verify(run_dir: str, step: int) -> None:
    """A damaged checkpoint is named before the env is built."""
    try:
        with RunCheckpoints(run_dir, create=False) as ck:
            ck.verify(step)
    except DamagedCheckpoint as e:
        raise e.with_hint(_resume_hint(run_dir, e)) from None


class _Trainer:
    """The Python outer loop of one run: its folder, checkpoints, logs, progress bar and the
    compiled chunk. `steps` is the step reached, `saved` the last checkpoint in the run folder."""

    def __init__(self, run: RunConfig, run_dir: str, reached: int | None, replacing: bool, started: float,
                 launched: float):
        self.run, self.run_dir, self.reached, self.replacing = run, run_dir, reached, replacing
        self.started, self.launched = started, launched
        self.lock: RunLock | None = None  # taken by train(), released once the run folder is closed
        # seconds: launch -> train(), compiling the chunk, launch -> the first training step
        self.startup = {"launch_to_train_s": started - launched}
        self.primary = is_primary()
        loop = run.loop
        self.seeds = [loop.seed + k for k in range(loop.num_seeds)]
        self.steps, self.saved = reached or 0, reached
        self.where = self.ckpt = self.tb = self.log = self.bar = None
        self.line_open = False  # the "compiling..." line awaits its time
        self.ended = None  # (what ended the run: "flat" or "budget", the step)
        self.greedy: dict[int, list[tuple[int, float]]] = {s: [] for s in self.seeds}  # (step, success)
        self.last: list[dict] = [{} for _ in self.seeds]
        self.finished: list[dict] = [{} for _ in self.seeds]  # the last chunk that finished episodes

    def prepare(self) -> None:
        """Builds the env and the learner and their initial state (nothing is written yet)."""
        from commq_mjx import training

        run, loop = self.run, self.run.loop
        self.env, self.agent = training.build(run)
        print(f"{run.learner.agent}: {self.env.describe()}\n  {self.agent.describe}; {loop.num_seeds} seed(s) x "
              f"{loop.num_worlds} worlds x {self.env.num_robots} robots on {jax.device_count()} device(s)\n"
              f"  {episode_line(run, self.env)}; gamma {run.learner.gamma:g}; {learning_line(run, self.agent)}",
              file=sys.stderr)
        self.mesh = training.make_mesh(loop.num_seeds, loop.num_worlds)
        self.carry = cli.call_interruptibly(training.init_carry, self.env, self.agent, loop.num_worlds,
                                            training.seed_keys(loop.seed, loop.num_seeds))

    def start(self, tensorboard: bool) -> None:
        """Opens the run folder (restoring the checkpoint of a resumed run) and compiles the chunk.
        In a multi-host run every process computes; process 0 alone writes the run directory."""
        if self.primary:
            with interrupts.deferred():  # a staging folder made is one stop() knows of
                self.where = RunDir(self.run_dir, replace=self.replacing, lock=self.lock)
            cli.check_interrupt()
        out_dir = self.where.path if self.primary else self.run_dir
        if self.reached is not None:
            self.carry = self._restore(out_dir)
        if self.primary:
            self.ckpt = RunCheckpoints(out_dir, keep=self.run.loop.keep, create=True)
        metrics_path = os.path.join(out_dir, METRICS_FILE) if self.primary else os.devnull
        self.curve = _GreedyCurve(self.env, self.agent, self.run,
                                  os.path.join(out_dir, CURVE_FILE) if self.primary else os.devnull, self.started,
                                  self.launched)
        if self.reached is not None and self.primary:
            for path in (metrics_path, self.curve.path):
                trim_metrics(path, self.reached)
        kept = os.path.join(self.run_dir, CURVE_FILE)  # every process: the stop rule must agree across them
        if self.reached is not None and os.path.isfile(kept):  # it reads the evaluations made before the resume
            for r in read_metrics(kept):
                if r.get("seed") in self.greedy and r["train/env_steps"] <= self.reached:
                    self.greedy[r["seed"]].append((r["train/env_steps"], r.get("eval/success_rate")))
        if self.primary:
            write_text_atomic(os.path.join(out_dir, CONFIG_FILE), dump_yaml(self.run))
        self._compile()
        self.tb = _TensorBoard(out_dir, self.seeds, tensorboard and self.primary)
        self.log = open(metrics_path, "a")

    def _compile(self) -> None:
        from commq_mjx import training

        loop = self.run.loop
        self.carry = cli.call_interruptibly(training.shard_carry, self.carry, self.mesh)
        self.line_open, t0 = True, time.perf_counter()
        print("compiling the training chunk (once per run)...", file=sys.stderr, end="", flush=True)
        chunk = training.make_chunk(self.env, self.agent, loop.num_worlds, loop.chunk, rollout_steps=loop.rollout_steps)
        self.step_fn = cli.call_interruptibly(training.compile_chunk, chunk, self.carry, self.mesh)
        if jax.process_count() > 1:  # the chunk's collectives start together, however long each compiled
            cli.call_interruptibly(devices.wait_for_all_processes)
        self.startup["compile_chunk_s"] = time.perf_counter() - t0
        print(f" {self.startup['compile_chunk_s']:.1f} s", file=sys.stderr)
        self.line_open = False
        cli.check_interrupt()  # Ctrl-C while compiling may have reached Python only in a callback XLA swallowed

    def _restore(self, out_dir: str):
        from commq_mjx import training
        try:
            with RunCheckpoints(out_dir, create=False) as reader:
                packed, _ = reader.restore(training.pack(self.env, self.carry), step=self.reached,
                                           verified=True)  # by _resumable_step
        except DamagedCheckpoint as e:
            raise e.with_hint(_resume_hint(self.run_dir, e)) from None
        return training.unpack(self.env, packed, self.carry)

    def loop(self, progress: bool) -> None:
        from commq_mjx import training

        loop = self.run.loop
        initial = None
        if self.steps == 0 and self.curve.due(0):  # the untrained policy, copied before the chunk donates it
            initial = jax.tree.map(jnp.copy, self.carry.agent)
        t0, done_before = time.perf_counter(), self.steps
        self.startup["launch_to_first_step_s"] = t0 - self.launched
        print(f"training from step {self.steps}, {t0 - self.launched:.1f} s after launch", file=sys.stderr)
        self.bar = tqdm(total=loop.steps, initial=self.steps, disable=not progress, unit="step", dynamic_ncols=True)
        while self.steps < loop.steps:
            cli.check_interrupt()
            # dispatched: runs while the step-0 evaluation compiles. Every wait on XLA below is in a
            # helper thread, so that Ctrl-C is heard while this one waits (cli.call_interruptibly).
            self.carry, m = cli.call_interruptibly(self.step_fn, self.carry)
            if initial is not None:
                self._greedy(0, initial)
                initial = None
            self.steps = cli.call_interruptibly(training.step_count, self.carry)
            if self.steps == done_before + loop.chunk:
                # above the bar, not into its line
                tqdm.write(f"first training chunk done {time.perf_counter() - self.launched:.1f} s after launch",
                           file=sys.stderr)
            self._log(cli.call_interruptibly(training.to_host, m))
            evaluated = self.curve.due(self.steps)
            if evaluated:
                self._greedy(self.steps)
            rate = (self.steps - done_before) / max(time.perf_counter() - t0, 1e-9)
            self.bar.update(loop.chunk)
            shown = {"steps/s": f"{rate:.0f}", "reward": f"{self.last[0]['train/mean_reward']:.3f}"}
            if self.agent.exploration == "epsilon-greedy":
                shown["eps"] = f"{self.last[0]['train/epsilon']:.2f}"
            self.bar.set_postfix(shown, refresh=False)
            # the flat rule reads evaluations only, and stops a run early: at the last step the budget ends it
            flat = evaluated and self.steps < loop.steps and self._flat()
            if self.steps % loop.checkpoint_every == 0 or self.steps >= loop.steps or flat:
                self._save()
            if flat:
                self.ended = ("flat", self.steps)
                tqdm.write(f"every seed's greedy success has flattened at step {self.steps} (loop.stop flat: the "
                           f"last {loop.flat_evals} evaluations within {loop.flat_tol:g}): stopping before "
                           f"loop.steps={loop.steps}", file=sys.stderr)
                break
        else:
            self.ended = ("budget", self.steps)

    def _flat(self) -> bool:
        """loop.stop flat: every seed's greedy success has flattened since exploration ended."""
        loop = self.run.loop
        if loop.stop != "flat" or self.steps < (self.run.learner.eps_decay_steps or 0):
            return False
        return all(M.flattened([v for _, v in self.greedy[s]], loop.flat_evals, loop.flat_tol) for s in self.seeds)

    def _log(self, host: dict) -> None:
        steps, loop = self.steps, self.run.loop
        for k, seed in enumerate(self.seeds):
            row = {"train/env_steps": steps, "seed": seed,
                   "train/robot_transitions": steps * loop.num_worlds * self.env.num_robots}
            row.update({name: float(v[k]) for name, v in host.items()})
            self.last[k] = row
            if row["train/episodes"] > 0:
                self.finished[k] = row
            self.log.write(_json_line(row))
            self.tb.write(seed, row, steps)
        self.log.flush()

    def _greedy(self, steps: int, agent_states=None) -> None:
        agent_states = self.carry.agent if agent_states is None else agent_states
        for row in self.curve(agent_states, steps, self.seeds):
            self.tb.write(row["seed"], row, steps)
            self.greedy[row["seed"]].append((steps, row.get("eval/success_rate")))

    def _save(self) -> None:
        from commq_mjx import training
        score = sum(r["train/mean_reward"] for r in self.last) / len(self.last)
        rows = [{a: _finite(b) for a, b in r.items()} for r in self.last]
        state = cli.call_interruptibly(training.to_host, training.pack(self.env, self.carry))  # every process gathers
        if not self.primary:
            return
        self.ckpt.save(self.steps, state, _meta(self.run, self.env, self.agent, rows), score=score)
        if self.where.replacing:  # the new run has a checkpoint: swap it in for the old one
            cli.check_interrupt()  # but never once Ctrl-C was pressed, even if its exception was lost
            self.ckpt.close()
            self.where.commit()
            self.ckpt = RunCheckpoints(self.where.path, keep=self.run.loop.keep, create=True)
            self.curve.path = os.path.join(self.where.path, CURVE_FILE)  # open files moved with it
        else:
            self.where.commit()
        self.saved = self.steps

    def stop(self) -> None:
        """Closes what the run holds open; a run that saved nothing removes what it wrote."""
        if self.line_open:
            print(file=sys.stderr)  # whatever is said next gets a line of its own
            self.line_open = False
        try:
            for thing in (self.bar, self.log, self.ckpt, self.tb):
                if thing is not None:
                    thing.close()
        finally:
            self.bar = self.log = self.ckpt = self.tb = None
            if self.where is not None:
                self.where.abandon()

    def stopped_line(self, how: str) -> str:
        """What a run stopped before its end kept, and the command that continues it."""
        at = f"{how} at step {self.steps} of {self.run.loop.steps}"
        if self.saved is not None:
            folder = os.path.join(self.run_dir, "latest", str(self.saved))
            return (f"{at}; the last checkpoint is step {self.saved} in {folder}; continue with: "
                    f"{suggest('train.train')} --out {shlex.quote(self.run_dir)} --resume")
        first = min(self.run.loop.checkpoint_every, self.run.loop.steps)
        kept = f"the run in {self.run_dir} is as it was" if self.replacing else f"nothing was kept in {self.run_dir}"
        return f"{at}, before the first checkpoint (step {first}): {kept}; run the same command again to start over"

    def result(self) -> list[dict]:
        out = []
        for row, fin in zip(self.last, self.finished):
            row = dict(row)
            for key in ("train/episode_return", "train/success_rate", "train/episode_length"):
                row[key] = fin.get(key)
            row["train/last_finished_at"] = fin.get("train/env_steps")
            out.append(row)
        return out


def _resume_hint(run_dir: str, e) -> str:
    if e.latest:
        return (f"to resume from step {e.latest[-1]}, move {os.path.join(run_dir, 'latest', str(e.step))} aside "
                f"and pass --resume again; `{suggest('eval.evaluate')} {shlex.quote(run_dir)} --step N` (or --best) "
                f"evaluates an intact one")
    if e.best is not None:
        return f"`{suggest('eval.evaluate')} {shlex.quote(run_dir)} --best` evaluates the intact best one"
    return "no intact checkpoint is left: train it again with --overwrite"
