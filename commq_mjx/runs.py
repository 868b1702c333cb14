"""Run directories: what a training run writes, how it is read back, and how a command decides,
before touching anything, whether it may write where it was asked to.

    RUN_DIR/run.yaml        the resolved run config (also stored in every checkpoint's meta)
    RUN_DIR/metrics.jsonl   one row per (chunk, seed)
    RUN_DIR/curve.jsonl     greedy evaluations on held-out layouts, one row per (step, seed)
    RUN_DIR/latest/<step>/  the last `keep` checkpoints;  RUN_DIR/best/<step>/  the best one
    RUN_DIR/tb/             TensorBoard events (when on)
    RUN_DIR/summary.json    per seed: steps, episodes, training success, the last greedy evaluation

A command that replaces a run (`--overwrite`) builds the new one beside it and swaps it in only
once the new run has written its first checkpoint, so a run that fails early loses nothing; it
never replaces a directory that is not a run directory. A new run that stops before its first
checkpoint (an error, Ctrl-C) removes what it wrote, so the same command can simply run again.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile

from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.config import RunConfig, from_dict, validate

FORMAT = 2  # of a checkpoint's meta; 1 = written before the run config (no 'run' key)
METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "curve.jsonl"
CONFIG_FILE = "run.yaml"
SUMMARY_FILE = "summary.json"
RUN_MARKERS = ("latest", METRICS_FILE, CURVE_FILE, CONFIG_FILE)
RUN_FILES = RUN_MARKERS + ("best", "tb", SUMMARY_FILE)  # every name a run writes in its folder


class RunError(RuntimeError):
    """A run cannot start or be read: the message says why and what to pass."""


def is_run_dir(path: str) -> bool:
    return os.path.isdir(path) and any(os.path.exists(os.path.join(path, m)) for m in RUN_MARKERS)


def check_format(meta: dict, where: str) -> None:
    fmt = meta.get("format")
    if fmt != FORMAT or "run" not in meta:
        raise CheckpointError(
            f"{where} was written in checkpoint format {fmt} (commq_mjx before 0.2, flat training options); "
            f"this version reads format {FORMAT}: retrain it with `python -m train.train --out {where}` "
            f"and the options it was made with")


def stored_run(run_dir: str, best: bool = False, step: int | None = None) -> tuple[RunConfig, dict]:
    """The run config and checkpoint meta of a run directory (latest, or best, checkpoint; or
    checkpoint `step` of latest/)."""
    if not os.path.isdir(run_dir):
        raise RunError(f"no run directory at {run_dir!r}")
    with RunCheckpoints(run_dir, create=False) as ck:
        meta = ck.read_meta(step, best=best)
    check_format(meta, run_dir)
    try:
        return validate(from_dict(meta["run"])), meta
    except ValueError as e:
        raise RunError(f"{run_dir!r} holds a run config this version cannot use: {e}") from e


def _writable_parent(path: str, field: str) -> None:
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise RunError(f"{field}={path!r} is invalid: {parent!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunError(f"{field}={path!r} is invalid: cannot write under {parent!r} (read-only or no permission)")


def check_output_dir(path: str, field: str = "out", run_dir: str | None = None,
                     replaceable: tuple[str, ...] = ()) -> None:
    """Raises RunError unless a command may create (or replace) the folder `path` for its own
    output: not a file; writable; not the run directory `run_dir`, anything holding it, or any of
    its checkpoints and logs; and, if it exists, holding nothing but the names in `replaceable`."""
    a = os.path.abspath(path)
    if os.path.exists(a) and not os.path.isdir(a):
        raise RunError(f"{field}={path!r} is invalid: it is a file, not a folder")
    if run_dir is not None:
        b = os.path.abspath(run_dir)
        rel = os.path.relpath(a, b)
        inside = not rel.startswith("..") and rel != "."
        if a == b or b.startswith(a + os.sep) or (inside and rel.split(os.sep)[0] in RUN_FILES):
            raise RunError(f"{field}={path!r} is invalid: it would write over the run {run_dir!r} or its "
                           f"checkpoints; choose another folder")
    if os.path.isdir(a):
        stray = sorted(set(os.listdir(a)) - set(replaceable))
        if stray:
            raise RunError(f"{field}={path!r} is invalid: it already holds {stray[:3]} that this command did not "
                           f"write; choose a new or empty folder")
        if not os.access(a, os.W_OK | os.X_OK):
            raise RunError(f"{field}={path!r} is invalid: the folder is read-only")
    _writable_parent(a, field)


def plan_run_dir(run_dir: str, resume: bool, overwrite: bool) -> None:
    """Every check of where a run will write, before anything is written."""
    if resume and overwrite:
        raise RunError("overwrite=True is invalid with resume=True: allowed one of them")
    if os.path.exists(run_dir) and not os.path.isdir(run_dir):
        raise RunError(f"out={run_dir!r} is invalid: it is a file, not a folder")
    if resume:
        if not os.path.isdir(os.path.join(run_dir, "latest")):
            raise RunError(f"--resume: no run to resume at {run_dir!r}")
        if not os.access(run_dir, os.W_OK | os.X_OK):
            raise RunError(f"out={run_dir!r} is invalid: the run folder is read-only")
        return
    exists = os.path.isdir(run_dir) and bool(os.listdir(run_dir))
    if os.path.isdir(run_dir) and not exists and not os.access(run_dir, os.W_OK | os.X_OK):
        raise RunError(f"out={run_dir!r} is invalid: the folder is read-only; allowed a folder this user can write")
    if exists and not overwrite:
        raise RunError(f"run directory {run_dir!r} already exists: pass --resume to continue it or "
                       f"--overwrite to replace it")
    if exists and not is_run_dir(run_dir):
        raise RunError(f"out={run_dir!r} is invalid with --overwrite: it is not a run directory (no latest/, "
                       f"{METRICS_FILE} or {CONFIG_FILE}); refusing to replace it")
    _writable_parent(run_dir, "out")


def swap_in(staged: str, final: str) -> None:
    """Puts the folder `staged` at `final`, replacing what is there: the old folder is renamed
    aside first and removed only once the new one is in place, so no failure loses both."""
    if not os.path.exists(final):
        os.replace(staged, final)
        return
    old = tempfile.mkdtemp(prefix=f".{os.path.basename(os.path.abspath(final))}.old-",
                           dir=os.path.dirname(os.path.abspath(final)))
    os.rmdir(old)
    os.replace(final, old)
    try:
        os.replace(staged, final)
    except BaseException:
        os.replace(old, final)
        raise
    shutil.rmtree(old, ignore_errors=True)


class RunDir:
    """Where a run writes: the run directory itself, or (when it replaces an existing run) a
    staging folder beside it that `commit` swaps in once the run has saved a checkpoint."""

    def __init__(self, run_dir: str, replace: bool):
        self.final = run_dir
        self.replacing = replace and os.path.isdir(run_dir) and bool(os.listdir(run_dir))
        self.created = not os.path.exists(run_dir)
        self.was_empty = os.path.isdir(run_dir) and not os.listdir(run_dir)
        self.saved = False
        if self.replacing:
            parent = os.path.dirname(os.path.abspath(run_dir))
            self.path = tempfile.mkdtemp(prefix=f".{os.path.basename(os.path.abspath(run_dir))}.new-", dir=parent)
            os.chmod(self.path, 0o755)
        else:
            os.makedirs(run_dir, exist_ok=True)
            self.path = run_dir

    def commit(self) -> None:
        """Marks the run as saved and swaps the staged run in for the old one (once)."""
        self.saved = True
        if not self.replacing:
            return
        swap_in(self.path, self.final)
        self.path, self.replacing = self.final, False

    def abandon(self) -> None:
        """Removes what a run that never saved a checkpoint wrote: its staging folder, the run
        folder if this run created it, or the run's files in a folder that was empty before.
        Without a checkpoint they cannot be resumed, and they would block the same command."""
        if self.saved:
            return
        if self.replacing or self.created:
            shutil.rmtree(self.path, ignore_errors=True)
        elif self.was_empty:
            for name in RUN_FILES:
                _remove(os.path.join(self.path, name))


def _remove(path: str) -> None:
    if os.path.isdir(path):
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.exists(path):
        os.remove(path)


def read_metrics(path: str) -> list[dict]:
    """Rows of a metrics.jsonl; a last line cut short by a kill (no newline after it, not valid
    JSON) is dropped, any other unreadable line is an error naming the file and line."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        text = f.read()
    lines = text.split("\n")
    tail = lines.pop() if not text.endswith("\n") else ""
    rows = []
    for i, line in enumerate(lines):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise RunError(f"{path}: line {i + 1} is not valid JSON ({e.msg}); the file is damaged") from None
    if tail.strip():
        try:
            rows.append(json.loads(tail))
        except json.JSONDecodeError:
            pass  # half written when the run was stopped; the rows before it stand
    return rows


def trim_metrics(path: str, upto: int) -> None:
    """On resume, drop rows logged after the checkpoint (they will be produced again)."""
    if os.path.exists(path):
        rows = [r for r in read_metrics(path) if r["train/env_steps"] <= upto]
        write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))
