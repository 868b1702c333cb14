"""Checkpoints: the only module that imports orbax.

A run directory holds `latest/` (the last `keep` checkpoints) and `best/` (the best one by a
scalar metric), each step a folder with the full train pytree and a JSON `meta` (configs, code
version, metrics). Orbax writes each step to a temporary folder and renames it when complete,
so a killed save leaves the earlier checkpoints restorable. Once orbax has finished, each step
folder gets a list of its files with their sizes and SHA-256 (`FILE_LIST`); a restore checks it
first, so a damaged file is named in one line with the steps that are still intact (orbax itself
reads a truncated array file with a flood of asyncio tracebacks, and a damaged `manifest.ocdbt`
it may not notice at all). A step written before the list existed is read as it was.

Restores always go against an abstract target (shapes, dtypes, pytree types) placed on a device
of this process, so optax NamedTuples stay NamedTuples and a checkpoint written on a GPU
restores on a CPU-only machine.
"""

from __future__ import annotations

import gc
import hashlib
import json
import logging
import os
import shutil
import time
from typing import Any

import jax
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not match what it is restored into."""


class DamagedCheckpoint(CheckpointError):
    """A checkpoint's files are not what was written. `latest` (the intact steps of latest/)
    and `best` (the intact best step, or None) say what can be used instead."""

    def __init__(self, message: str, step: int, latest: list[int], best: int | None):
        super().__init__(message)
        self.step, self.latest, self.best = step, latest, best

    def with_hint(self, hint: str) -> "DamagedCheckpoint":
        return DamagedCheckpoint(f"{self}; {hint}", self.step, self.latest, self.best)


FILE_LIST = "commq_files.json"  # in a step folder: {relative path: [size, sha256]} of orbax's files


def _digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(step_dir: str) -> dict[str, list]:
    out = {}
    for root, _, names in os.walk(step_dir):
        for name in names:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, step_dir)
            if rel != FILE_LIST:
                out[rel] = [os.path.getsize(path), _digest(path)]
    return out


def write_file_list(step_dir: str) -> None:
    write_text_atomic(os.path.join(step_dir, FILE_LIST), json.dumps(_files(step_dir), sort_keys=True))


def damage(step_dir: str) -> str | None:
    """Why the step folder differs from what was written (None: intact, or written before file
    lists existed)."""
    path = os.path.join(step_dir, FILE_LIST)
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            written = json.load(f)
    except (OSError, json.JSONDecodeError):
        return f"its file list {FILE_LIST} is unreadable"
    for rel, (size, sha) in sorted(written.items()):
        full = os.path.join(step_dir, rel)
        if not os.path.isfile(full):
            return f"{rel} is missing"
        if os.path.getsize(full) != size:
            return f"{rel} has {os.path.getsize(full)} bytes where {size} were written"
        if _digest(full) != sha:
            return f"{rel} differs from what was written"
    return None


def _abstract(target: Any, device: jax.Device | None = None) -> Any:
    sharding = jax.sharding.SingleDeviceSharding(device or jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), target)


def _manager(directory: str, keep: int | None, create: bool, best: bool) -> ocp.CheckpointManager:
    # A writer (create=True) removes the temporary folders a killed or failed save left behind.
    # The state is saved from host arrays by this process alone (in a multi-host run, process 0),
    # so no other process takes part in the save.
    me = jax.process_index()
    opts = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=create, enable_async_checkpointing=False, cleanup_tmp_directories=create,
        best_fn=(lambda m: m["score"]) if best else None, best_mode="max",
        multiprocessing_options=ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me}),
    )
    return ocp.CheckpointManager(os.path.abspath(directory), options=opts)


class RunCheckpoints:
    """Latest-k and best checkpoints of one run directory."""

    def __init__(self, run_dir: str, keep: int = 3, create: bool = True):
        self.run_dir = run_dir
        if not create and not os.path.isdir(os.path.join(run_dir, "latest")):
            raise CheckpointError(f"no checkpoints under {run_dir!r} (expected a 'latest/' folder)")
        self._latest = _manager(os.path.join(run_dir, "latest"), keep, create, best=False)
        self._best = _manager(os.path.join(run_dir, "best"), 1, create, best=True)
        self._best_score = None
        b = self._best.best_step() if self._best.all_steps() else None
        if b is not None:
            self._best_score = self.read_meta(b, best=True).get("score")

    def save(self, step: int, state: Any, meta: dict, score: float | None = None) -> None:
        """Saves `step` to best/ (when its score is the best so far) and then to latest/, so a
        save that fails half way leaves latest/ at an earlier step and a resumed run repeats
        the lost step, its best score included. A failed save raises CheckpointError and leaves
        no temporary folder behind."""
        meta = {**meta, "step": int(step), "score": None if score is None else float(score)}
        args = ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta))
        better = score is not None and (self._best_score is None or score > self._best_score)
        for mgr, what in ((self._best, "best") if better else (None, None), (self._latest, "latest")):
            if mgr is None:
                continue
            try:
                kw = {"metrics": {"score": float(score)}} if mgr is self._best else {}
                mgr.save(step, args=args, force=True, **kw)
                mgr.wait_until_finished()
                write_file_list(self._step_dir(mgr, step))
            except KeyboardInterrupt:  # Ctrl-C: the earlier checkpoints stand, the half-written one goes
                _remove_tmp(str(mgr.directory))
                raise
            except Exception as e:  # disk full, read-only folder, ...: orbax raises many types
                _remove_tmp(str(mgr.directory))
                raise CheckpointError(f"saving checkpoint {step} to {what}/ under {self.run_dir!r} failed: "
                                      f"{type(e).__name__}: {str(e)[:200]}") from e
        if better:
            self._best_score = float(score)

    def latest_step(self) -> int | None:
        return self._latest.latest_step()

    def steps(self) -> list[int]:
        """The steps kept under latest/, in order."""
        return sorted(self._latest.all_steps())

    def best_step(self) -> int | None:
        return self._best.best_step() if self._best.all_steps() else None

    def read_meta(self, step: int | None = None, best: bool = False) -> dict:
        mgr = self._best if best else self._latest
        step = self._pick(mgr, step, best)
        path = os.path.join(self._step_dir(mgr, step), "meta", "metadata")
        try:
            with open(path) as f:
                return json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise self.damaged(step, best, f"meta/metadata is unreadable: {e}") from None

    @staticmethod
    def _step_dir(mgr, step: int) -> str:
        return os.path.join(str(mgr.directory), str(step))

    def intact(self) -> tuple[list[int], int | None]:
        """(intact steps of latest/, the best step if intact)."""
        latest = [s for s in sorted(self._latest.all_steps()) if damage(self._step_dir(self._latest, s)) is None]
        b = self.best_step()
        return latest, b if b is not None and damage(self._step_dir(self._best, b)) is None else None

    def damaged(self, step: int, best: bool, reason: str) -> DamagedCheckpoint:
        latest, b = self.intact()
        latest = [s for s in latest if best or s != step]
        b = None if best else b
        where = f"{'best' if best else 'latest'}/{step}"
        return DamagedCheckpoint(f"checkpoint {where} under {self.run_dir!r} is damaged ({reason}); intact: "
                                 f"latest {latest or 'none'}, best {'none' if b is None else b}", step, latest, b)

    def _pick(self, mgr, step, best):
        which = "best" if best else "latest"
        if step is None:
            step = mgr.best_step() if best else mgr.latest_step()
            if step is None:  # none in the folder asked for: say what the other one holds
                other, flag = (self._latest, "--step N") if best else (self._best, "--best")
                there = (f"; {'latest' if best else 'best'}/ holds {sorted(other.all_steps())} ({flag})"
                         if other.all_steps() else "")
                raise CheckpointError(f"no checkpoint in {which}/ under {self.run_dir!r}{there}")
        if step not in mgr.all_steps():
            raise CheckpointError(f"no checkpoint {step} in {which}/ under {self.run_dir!r}; "
                                  f"have {sorted(mgr.all_steps())}")
        return step

    def verify(self, step: int | None = None, best: bool = False) -> int:
        """The step (default: the latest, or the best), once its files are found as written;
        DamagedCheckpoint otherwise."""
        mgr = self._best if best else self._latest
        step = self._pick(mgr, step, best)
        reason = damage(self._step_dir(mgr, step))
        if reason is not None:
            raise self.damaged(step, best, reason)
        return step

    def restore(self, target: Any, step: int | None = None, best: bool = False,
                partial: bool = False, verified: bool = False) -> tuple[Any, dict]:
        """Restores (state, meta) into the structure of `target` (arrays or ShapeDtypeStructs).
        `partial`: `target` names a part of the saved state (e.g. `{"agent": ...}`) and only that
        part is read, so that a checkpoint of an older env state still yields its agent.
        `verified`: the caller has just verified this step's files (`verify`), so they are not
        hashed again."""
        mgr = self._best if best else self._latest
        step = self._pick(mgr, step, best) if verified else self.verify(step, best)
        meta = self.read_meta(step, best)
        how = (ocp.args.PyTreeRestore(item=_abstract(target), partial_restore=True) if partial
               else ocp.args.StandardRestore(_abstract(target)))
        try:
            out = mgr.restore(step, args=ocp.args.Composite(state=how))
        except Exception as e:  # orbax raises many types for a bad tree or a damaged file
            _drain_failed_reads()
            raise CheckpointError(f"checkpoint {step} under {self.run_dir!r} does not match the "
                                  f"expected state or is damaged: {type(e).__name__}: {str(e)[:300]}") from e
        state = out["state"]
        want = jax.tree.structure(target)
        if jax.tree.structure(state) != want:
            raise CheckpointError(f"checkpoint {step} under {self.run_dir!r} has a different structure")
        for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(target)):
            if a.shape != b.shape or a.dtype != b.dtype:
                raise CheckpointError(f"checkpoint {step} under {self.run_dir!r}: array {a.shape} "
                                      f"{a.dtype} where {b.shape} {b.dtype} is expected")
        return state, meta

    def close(self) -> None:
        self._latest.close()
        self._best.close()

    def __enter__(self) -> "RunCheckpoints":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _drain_failed_reads() -> None:
    """A failed restore leaves reads in flight in tensorstore's threads and orbax's tasks holding
    their errors. Let the reads finish (their callbacks print tracebacks from those threads, and
    CPython 3.11 formats tracebacks with one AST state shared by all threads, gh-106905), then
    collect the tasks with asyncio's "exception was never retrieved" report off: the
    CheckpointError says it once."""
    log = logging.getLogger("asyncio")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        time.sleep(0.5)
        gc.collect()
    finally:
        log.setLevel(level)


def _remove_tmp(directory: str) -> None:
    if os.path.isdir(directory):
        for name in os.listdir(directory):
            if ".orbax-checkpoint-tmp" in name:
                shutil.rmtree(os.path.join(directory, name), ignore_errors=True)


def write_text_atomic(path: str, text: str) -> None:
    """Writes `path` through a temporary file, so a reader never sees it half-written."""
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
