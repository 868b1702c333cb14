"""The training driver: the Python outer loop around the jitted chunk (`training.make_chunk`).

`train(run, out)` runs or resumes a run of `run.loop.num_seeds` seeds in one program: it checks
everything before writing, opens the run directory (`runs.RunDir`), restores a resumed run,
compiles the chunk once, then loops chunk by chunk writing metrics.jsonl, curve.jsonl (greedy
evaluations on held-out layouts), TensorBoard events and checkpoints, with a progress bar; the
closing summary.json says per seed what the run reached. `train/` is its command line, and
`eval.compare` and the time-to-solution benchmark call it directly.
"""

from __future__ import annotations

import os
import shlex
import sys
import time

import jax
import jax.numpy as jnp
from tqdm import tqdm

from commq_mjx import cli, devices, interrupts, layout
from commq_mjx import metrics as M
from commq_mjx.checkpoint import CheckpointError, DamagedCheckpoint, RunCheckpoints, write_text_atomic
from commq_mjx.config import RESUMABLE, RunConfig, differing, dump_yaml, identity, resolve, validate
from commq_mjx.fusion import FUSED_FIELDS, check_fusable, fusable, program_run  # noqa: F401  (driver.*)
from commq_mjx.launch import suggest
from commq_mjx.run_logs import GreedyCurve, TensorBoard, finite, json_line, meta
from commq_mjx.run_summary import read_summary, summary, summary_table, write_summary  # noqa: F401  (driver.*)
from commq_mjx.runs import (
    CONFIG_FILE,
    CURVE_FILE,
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

IMPORTED = time.perf_counter()  # "launch" in the start-up timings when the caller gives none
# commq_mjx.training (brax, MuJoCo, MJX) and tensorboardX are imported where a run needs them:
# seconds of import (docs/BENCHMARKS.md "Deferred imports") that the commands' --help and bad-input
# errors would otherwise wait for.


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


def lane_line(run: RunConfig) -> str:
    """What a lane of a fused program runs as its own: state, lambda, formation blend, exchange."""
    from commq_mjx.stages.world_spec import reward_weight
    c = run.control
    return (f"{run.learner.state} state, lambda {reward_weight(run.community, run.learner):g}, "
            f"blend {c.formation_blend:g}, exchange {'on' if c.exchange else 'off'}")


def train(run: RunConfig, out: str | None = None, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, tensorboard: bool = False, launched: float | None = None) -> list[dict]:
    """Runs (or resumes) a training run of `run.loop.num_seeds` seeds in one program; returns,
    per seed, the last chunk's metrics with the episode statistics of the last chunk that
    finished episodes. Every check runs before anything is written. Ctrl-C (or SIGTERM) raises
    `cli.Interrupted`, whose line says what was kept and how to continue. `launched`: the
    process's start (perf_counter), for the start-up timings printed."""
    return train_arms([run], [out], resume=resume, overwrite=overwrite, progress=progress, tensorboard=tensorboard,
                      launched=launched)[0]


def train_arms(runs: list[RunConfig], outs: list[str | None], *, resume: bool = False, overwrite: bool = False,
               progress: bool = True, tensorboard: bool = False, launched: float | None = None) -> list[list[dict]]:
    """`train` for several arms in one program: arms x seeds on the leading axis, the arms'
    differences (`FUSED_FIELDS`) carried as per-lane data, one compilation and one evaluation
    program for all. Each arm writes its own run directory, exactly as it would alone (run.yaml,
    logs, checkpoints of its seeds, summary.json), so evaluation, resume and merging read it as
    any run; lane (arm, seed k) computes what seed k of the arm computes alone, except that under
    `loop.stop flat` the program stops once every lane has flattened (an arm that flattened first
    trains on, and its summary.json says the program's stop). Resuming resumes every arm from the
    same step (or each alone, from its own folder). Returns `train`'s result per arm."""
    started = time.perf_counter()
    asked = [validate(r, jax.device_count(), devices.memory()) for r in runs]  # as given
    runs = [resolve(a) for a in asked]
    if len(outs) != len(runs):
        raise RunError(f"{len(outs)} output folders for {len(runs)} arms: allowed one per arm (None: the default)")
    check_fusable(runs)
    if len(runs) > 1:  # the program holds every arm's lanes: their memory together
        try:
            validate(runs[0].replace(**{"loop.num_seeds": len(runs) * runs[0].loop.num_seeds}), jax.device_count(),
                     devices.memory())
        except ValueError as e:
            raise RunError(f"the {len(runs)} arms do not fit one program ({e}); train them one by one "
                           f"(eval.compare --no-fuse)") from None
    run_dirs = [out or default_run_dir(r) for r, out in zip(runs, outs)]
    if len(set(map(os.path.abspath, run_dirs))) < len(run_dirs):
        raise RunError(f"the fused arms' run directories {run_dirs} are invalid: allowed one folder per arm")
    if is_primary():
        for d, a in zip(run_dirs, asked):
            plan_run_dir(d, resume, overwrite, a)
    reached = [_resumable_step(r, d) for r, d in zip(runs, run_dirs)] if resume else [None] * len(runs)
    if len(set(reached)) > 1:
        raise RunError(f"--resume of fused arms at different steps ({dict(zip(run_dirs, reached))}): allowed arms "
                       f"that stopped together; resume each alone")
    arms = [_Arm(r, d, overwrite and is_run_dir(d)) for r, d in zip(runs, run_dirs)]
    trainer = _Trainer(arms, reached[0], started=started, launched=IMPORTED if launched is None else launched)
    # Ctrl-C anywhere from here on gives the one line of what was kept: the clean-up runs with
    # stop signals deferred, so that no signal, however timed, leaves half a run folder behind.
    try:
        with cli.interruptible():
            try:
                if trainer.primary:
                    for arm, a in zip(arms, asked):
                        _lock(arm, a, resume, overwrite, reached[0])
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
                for arm in arms:
                    write_summary(arm.run_dir, arm.run, trainer.startup, trainer.ended)
    finally:
        with interrupts.deferred():
            for arm in arms:
                if arm.lock is not None:
                    arm.lock.release()
    return trainer.result()


def _lock(arm: "_Arm", run: RunConfig, resume: bool, overwrite: bool, reached: int | None) -> None:
    """Takes the arm's run directory's lock for the whole run (train_arms() releases it); the
    checks are made again once it is held, since another command may have written there after
    they were first made."""
    run_dir = arm.run_dir
    with interrupts.deferred():  # held and known to train_arms(), or neither: a signal here cannot lose it
        arm.lock = RunLock(run_dir).acquire()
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


class _Arm:
    """One arm of a (fused) run: its config, its folder and what it writes there; its seeds are
    lanes `lanes` of the program."""

    def __init__(self, run: RunConfig, run_dir: str, replacing: bool):
        self.run, self.run_dir, self.replacing = run, run_dir, replacing
        self.lock: RunLock | None = None  # taken by train_arms(), released once the run folder is closed
        self.seeds = [run.loop.seed + k for k in range(run.loop.num_seeds)]
        self.lanes = range(0)
        self.where = self.ckpt = self.tb = self.log = None
        self.curve_path = os.devnull

    def take(self, tree):
        """This arm's lanes of a (host) carry: every array but the replicated step count."""
        lo, hi = self.lanes.start, self.lanes.stop
        return jax.tree.map(lambda x: x[lo:hi] if getattr(x, "ndim", 0) else x, tree)


class _Trainer:
    """The Python outer loop of one program of one or more arms: their folders, checkpoints,
    logs, progress bar and the compiled chunk. `steps` is the step reached, `saved` the last
    checkpoint in the arms' folders."""

    def __init__(self, arms: list[_Arm], reached: int | None, started: float, launched: float):
        self.arms, self.reached, self.started, self.launched = arms, reached, started, launched
        self.run = run = arms[0].run  # the shapes and the loop: every arm's
        # seconds: launch -> train(), compiling the chunk, launch -> the first training step
        self.startup = {"launch_to_train_s": started - launched}
        self.primary = is_primary()
        loop = run.loop
        k = loop.num_seeds
        for i, arm in enumerate(arms):
            arm.lanes = range(i * k, (i + 1) * k)
        self.lanes = [(arm, seed) for arm in arms for seed in arm.seeds]
        self.steps, self.saved = reached or 0, reached
        self.bar = None
        self.line_open = False  # the "compiling..." line awaits its time
        self.ended = None  # (what ended the run: "flat" or "budget", the step)
        self.greedy: list[list[tuple[int, float]]] = [[] for _ in self.lanes]  # (step, success) per lane
        self.last: list[dict] = [{} for _ in self.lanes]
        self.finished: list[dict] = [{} for _ in self.lanes]  # the last chunk that finished episodes

    def prepare(self) -> None:
        """Builds the env and the learner and their initial state (nothing is written yet)."""
        from commq_mjx import training
        from commq_mjx.stages.world_spec import variant_of

        run, arms, loop = self.run, self.arms, self.run.loop
        k = loop.num_seeds
        self.env, self.agent = training.build(program_run([a.run for a in arms]))
        variants = [variant_of(a.run.community, a.run.learner, a.run.control) for a, _ in self.lanes]
        self.variants = training.lane_variants(self.env, len(self.lanes), variants)
        names = ", ".join(a.run.learner.agent for a in arms)
        fused = f"{len(arms)} arms ({names}) x " if len(arms) > 1 else ""
        if len(arms) > 1:  # the program's env is the union: each arm's own state, lambda and control
            names += " (" + "; ".join(f"{os.path.basename(os.path.normpath(a.run_dir))}: {lane_line(a.run)}"
                                     for a in arms) + ")"
        print(f"{names}: {self.env.describe(lanes=len(arms) > 1)}\n  {self.agent.describe}; {fused}{k} seed(s) x "
              f"{loop.num_worlds} worlds x {self.env.num_robots} robots on {jax.device_count()} device(s)\n"
              f"  {episode_line(run, self.env)}; gamma {run.learner.gamma:g}; {learning_line(run, self.agent)}",
              file=sys.stderr)
        self.mesh = training.make_mesh(len(self.lanes), loop.num_worlds)
        keys = jnp.concatenate([training.seed_keys(loop.seed, k)] * len(arms))  # lane (arm, k): seed k's key
        self.carry = cli.call_interruptibly(training.init_carry, self.env, self.agent, loop.num_worlds, keys,
                                            variants)

    def start(self, tensorboard: bool) -> None:
        """Opens the arms' folders (restoring the checkpoints of a resumed run) and compiles the
        chunk. In a multi-host run every process computes; process 0 alone writes the folders."""
        if self.primary:
            for arm in self.arms:
                with interrupts.deferred():  # a staging folder made is one stop() knows of
                    arm.where = RunDir(arm.run_dir, replace=arm.replacing, lock=arm.lock)
                cli.check_interrupt()
        out_dirs = [arm.where.path if self.primary else arm.run_dir for arm in self.arms]
        if self.reached is not None:
            self.carry = self._restore(out_dirs)
        for arm, out_dir in zip(self.arms, out_dirs):
            if self.primary:
                arm.ckpt = RunCheckpoints(out_dir, keep=arm.run.loop.keep, create=True)
                arm.curve_path = os.path.join(out_dir, CURVE_FILE)
            metrics_path = os.path.join(out_dir, METRICS_FILE) if self.primary else os.devnull
            if self.reached is not None and self.primary:
                for path in (metrics_path, arm.curve_path):
                    trim_metrics(path, self.reached)
            kept = os.path.join(arm.run_dir, CURVE_FILE)  # every process: the stop rule must agree across them
            if self.reached is not None and os.path.isfile(kept):  # it reads the evaluations made before the resume
                for r in read_metrics(kept):
                    if r.get("seed") in arm.seeds and r["train/env_steps"] <= self.reached:
                        lane = arm.lanes[arm.seeds.index(r["seed"])]
                        self.greedy[lane].append((r["train/env_steps"], r.get("eval/success_rate")))
            if self.primary:
                write_text_atomic(os.path.join(out_dir, CONFIG_FILE), dump_yaml(arm.run))
            arm.log = open(metrics_path, "a")
        self.curve = GreedyCurve(self.env, self.agent, self.run, self.variants, self.started, self.launched)
        self._compile()
        for arm, out_dir in zip(self.arms, out_dirs):
            arm.tb = TensorBoard(out_dir, arm.seeds, tensorboard and self.primary)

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

    def _restore(self, out_dirs: list[str]):
        from commq_mjx import training

        template, parts = training.pack(self.env, self.carry), []
        for arm, out_dir in zip(self.arms, out_dirs):
            try:
                with RunCheckpoints(out_dir, create=False) as reader:
                    packed, _ = reader.restore(arm.take(template), step=self.reached,
                                               verified=True)  # by _resumable_step
            except DamagedCheckpoint as e:
                raise e.with_hint(_resume_hint(arm.run_dir, e)) from None
            parts.append(packed)
        whole = jax.tree.map(lambda *x: jnp.concatenate(x) if getattr(x[0], "ndim", 0) else x[0], *parts)
        return training.unpack(self.env, whole, self.carry)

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
        """loop.stop flat: every lane's greedy success has flattened since exploration ended (a
        fused program stops when its last arm has flattened)."""
        loop = self.run.loop
        if loop.stop != "flat" or self.steps < (self.run.learner.eps_decay_steps or 0):
            return False
        return all(M.flattened([v for _, v in g], loop.flat_evals, loop.flat_tol) for g in self.greedy)

    def _log(self, host: dict) -> None:
        steps, loop = self.steps, self.run.loop
        for k, (arm, seed) in enumerate(self.lanes):
            row = {"train/env_steps": steps, "seed": seed,
                   "train/robot_transitions": steps * loop.num_worlds * self.env.num_robots}
            row.update({name: float(v[k]) for name, v in host.items()})
            self.last[k] = row
            if row["train/episodes"] > 0:
                self.finished[k] = row
            arm.log.write(json_line(row))
            arm.tb.write(seed, row, steps)
        for arm in self.arms:
            arm.log.flush()

    def _greedy(self, steps: int, agent_states=None) -> None:
        agent_states = self.carry.agent if agent_states is None else agent_states
        rows = self.curve(agent_states, steps, [seed for _, seed in self.lanes])
        for arm in self.arms:
            with open(arm.curve_path, "a") as f:
                for k in arm.lanes:
                    f.write(json_line(rows[k]))
        for k, ((arm, seed), row) in enumerate(zip(self.lanes, rows)):
            arm.tb.write(seed, row, steps)
            self.greedy[k].append((steps, row.get("eval/success_rate")))

    def _save(self) -> None:
        from commq_mjx import training
        state = cli.call_interruptibly(training.to_host, training.pack(self.env, self.carry))  # every process gathers
        if not self.primary:
            return
        for arm in self.arms:
            last = [self.last[k] for k in arm.lanes]
            score = sum(r["train/mean_reward"] for r in last) / len(last)
            rows = [{a: finite(b) for a, b in r.items()} for r in last]
            arm.ckpt.save(self.steps, arm.take(state), meta(arm.run, self.env, self.agent, rows), score=score)
        if any(arm.where.replacing for arm in self.arms):
            cli.check_interrupt()  # never swap once Ctrl-C was pressed, even if its exception was lost; nor half
        for arm in self.arms:
            if arm.where.replacing:  # the new run has a checkpoint: swap it in for the old one
                arm.ckpt.close()
                arm.where.commit()
                arm.ckpt = RunCheckpoints(arm.where.path, keep=arm.run.loop.keep, create=True)
                arm.curve_path = os.path.join(arm.where.path, CURVE_FILE)  # open files moved with it
            else:
                arm.where.commit()
        self.saved = self.steps

    def stop(self) -> None:
        """Closes what the run holds open; an arm that saved nothing removes what it wrote."""
        if self.line_open:
            print(file=sys.stderr)  # whatever is said next gets a line of its own
            self.line_open = False
        try:
            if self.bar is not None:
                self.bar.close()
        finally:
            self.bar = None
            for arm in self.arms:
                try:
                    for thing in (arm.log, arm.ckpt, arm.tb):
                        if thing is not None:
                            thing.close()
                finally:
                    arm.log = arm.ckpt = arm.tb = None
                    if arm.where is not None:
                        arm.where.abandon()

    def stopped_line(self, how: str) -> str:
        """What a run stopped before its end kept, and the command that continues it."""
        at = f"{how} at step {self.steps} of {self.run.loop.steps}"
        if self.saved is not None:
            folders = ", ".join(os.path.join(a.run_dir, "latest", str(self.saved)) for a in self.arms)
            how_on = "; ".join(f"{suggest('train.train')} --out {shlex.quote(a.run_dir)} --resume" for a in self.arms)
            return f"{at}; the last checkpoint is step {self.saved} in {folders}; continue with: {how_on}"
        first = min(self.run.loop.checkpoint_every, self.run.loop.steps)
        kept = "; ".join(f"the run in {a.run_dir} is as it was" if a.replacing else f"nothing was kept in {a.run_dir}"
                         for a in self.arms)
        return f"{at}, before the first checkpoint (step {first}): {kept}; run the same command again to start over"

    def result(self) -> list[list[dict]]:
        out = []
        for row, fin in zip(self.last, self.finished):
            row = dict(row)
            for key in ("train/episode_return", "train/success_rate", "train/episode_length"):
                row[key] = fin.get(key)
            row["train/last_finished_at"] = fin.get("train/env_steps")
            out.append(row)
        return [[out[k] for k in arm.lanes] for arm in self.arms]


def _resume_hint(run_dir: str, e) -> str:
    if e.latest:
        return (f"to resume from step {e.latest[-1]}, move {os.path.join(run_dir, 'latest', str(e.step))} aside "
                f"and pass --resume again; `{suggest('eval.evaluate')} {shlex.quote(run_dir)} --step N` (or --best) "
                f"evaluates an intact one")
    if e.best is not None:
        return f"`{suggest('eval.evaluate')} {shlex.quote(run_dir)} --best` evaluates the intact best one"
    return "no intact checkpoint is left: train it again with --overwrite"
