"""Run directories: what a training run writes, how it is read back, and how a command decides,
before touching anything, whether it may write where it was asked to.

    RUN_DIR/run.yaml        the resolved run config (also stored in every checkpoint's meta)
    RUN_DIR/metrics.jsonl   one row per (chunk, seed)
    RUN_DIR/curve.jsonl     greedy evaluations on held-out layouts, one row per (step, seed)
    RUN_DIR/latest/<step>/  the last `keep` checkpoints;  RUN_DIR/best/<step>/  the best one
    RUN_DIR/tb/             TensorBoard events (when on)
    RUN_DIR/summary.json    per seed: steps, episodes, training success, the last greedy evaluation
    RUN_DIR/.lock           while a command writes the run: its pid, host and start (`RunLock`)

A command that replaces a run (`--overwrite`) builds the new one beside it and swaps it in only
once the new run has written its first checkpoint, so a run that fails early loses nothing; it
never replaces a directory that is not a run directory. A new run that stops before its first
checkpoint (an error, Ctrl-C) removes what it wrote, so the same command can simply run again;
what a killed (SIGKILL) `--overwrite` run leaves beside the folder, the next run on it removes
and says so (`clear_stale_staging`).
One command at a time writes a run directory (`runlock`): the second is refused with the first one's pid.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import sys
import tempfile

from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.config import RESUMABLE, RunConfig, differing, flatten, from_dict, identity, read_file, resolve, validate
from commq_mjx.launch import suggest
from commq_mjx.runlock import LOCK_FILE, RunError, RunLock, check_not_in_use, describe_holder, in_use

FORMAT = 2  # of a checkpoint's meta; 1 = written before the run config (no 'run' key)
METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "curve.jsonl"
CONFIG_FILE = "run.yaml"
SUMMARY_FILE = "summary.json"
RUN_MARKERS = ("latest", METRICS_FILE, CURVE_FILE, CONFIG_FILE)
RUN_FILES = RUN_MARKERS + ("best", "tb", SUMMARY_FILE)  # every name a run writes in its folder


def is_run_dir(path: str) -> bool:
    return os.path.isdir(path) and any(os.path.exists(os.path.join(path, m)) for m in RUN_MARKERS)


# What the default run directory's name spells out; with RESUMABLE, left out of its options' hash.
NAMED = ("learner.name", "learner.state", "scenario.name", "scenario.num_robots", "scenario.num_communities",
         "loop.seed", "loop.num_seeds")


def default_run_dir(run: RunConfig) -> str:
    """checkpoints/<agent>-<scenario>-n<N>-k<K>-s<seed>[-<last seed>], with `-c<hash>` of every
    other option that differs from its default: runs with different options get different
    folders, and a resumed run's longer loop.steps (RESUMABLE) finds its own."""
    name = run.run_name
    if run.loop.num_seeds > 1:
        name += f"-{run.loop.seed + run.loop.num_seeds - 1}"
    other = options_beyond_defaults(run)
    if other:
        name += "-c" + hashlib.sha256(json.dumps(other, sort_keys=True).encode()).hexdigest()[:6]
    return os.path.join("checkpoints", name)


def options_beyond_defaults(run: RunConfig) -> dict:
    """The dotted fields of the run's identity that differ from the defaults', besides NAMED and
    RESUMABLE (both resolved, so that what follows from loop.steps is no difference)."""
    base = RunConfig().replace(**{k: _field(run, k) for k in NAMED + RESUMABLE})
    mine, theirs = flatten(identity(resolve(run))), flatten(identity(resolve(base)))
    return {k: v for k, v in mine.items() if k not in NAMED + RESUMABLE and theirs.get(k) != v}


def _field(run: RunConfig, dotted: str):
    for name in dotted.split("."):
        run = getattr(run, name)
    return run


def check_format(meta: dict, where: str) -> None:
    fmt = meta.get("format")
    if fmt != FORMAT or "run" not in meta:
        raise CheckpointError(
            f"{where} was written in checkpoint format {fmt} (commq_mjx before 0.2, flat training options); "
            f"this version reads format {FORMAT}: retrain it with `{suggest('train.train')} --out {where}` "
            f"and the options it was made with")


def stored_run(run_dir: str, best: bool = False, step: int | None = None) -> tuple[RunConfig, dict]:
    """The run config and checkpoint meta of a run directory (latest, or best, checkpoint; or
    checkpoint `step` of latest/)."""
    if os.path.exists(run_dir) and not os.path.isdir(run_dir):
        raise RunError(f"run directory {run_dir!r} is invalid: it is a file, not a folder")
    if not os.path.isdir(run_dir):
        raise RunError(f"no run directory at {run_dir!r}")
    if step is None:
        _check_has_checkpoint(run_dir, best)
    with RunCheckpoints(run_dir, create=False) as ck:
        meta = ck.read_meta(step, best=best)
    check_format(meta, run_dir)
    try:
        return validate(from_dict(meta["run"])), meta
    except ValueError as e:
        raise RunError(f"{run_dir!r} holds a run config this version cannot use: {e}") from e


def _check_has_checkpoint(run_dir: str, best: bool) -> None:
    """A run that has not saved yet (training, or stopped before its first save) is named as such;
    one with checkpoints in latest/ or best/ (if not the one asked for) is left to RunCheckpoints."""
    which = os.path.join(run_dir, "best" if best else "latest")
    if any(os.path.isdir(d) and any(n.isdigit() for n in os.listdir(d))
           for d in (os.path.join(run_dir, "latest"), os.path.join(run_dir, "best"))):
        return
    holder = in_use(run_dir)
    if holder is None and not os.path.exists(os.path.join(run_dir, CONFIG_FILE)):
        return  # not a run directory: RunCheckpoints says what it lacks
    try:
        loop = read_file(os.path.join(run_dir, CONFIG_FILE)).get("loop", {})
        first = f" (step {min(int(loop['checkpoint_every']), int(loop['steps']))})"
    except (ValueError, KeyError, TypeError, AttributeError):
        first = ""
    if holder is not None:
        raise RunError(f"{run_dir!r} has no checkpoint yet: it is being trained by {describe_holder(holder)}, which "
                       f"has not reached its first checkpoint{first}; evaluate or resume it once {which}/ holds one")
    raise RunError(f"{run_dir!r} has no checkpoint: its training stopped before the first one{first}, so there is "
                   f"nothing to evaluate or resume; train it again with `{suggest('train.train')} --config "
                   f"{shlex.quote(os.path.join(run_dir, CONFIG_FILE))} --out {shlex.quote(run_dir)} --overwrite`")


def check_config_file(run_dir: str, meta: dict) -> None:
    """--resume continues the run its checkpoint holds (`meta`): a run.yaml deleted or edited
    since is refused, naming the fields, rather than written over without a word."""
    path = os.path.join(run_dir, CONFIG_FILE)
    back = (f"`{suggest('train.train')} --out {shlex.quote(run_dir)} --resume --print-config > {shlex.quote(path)}` "
            f"writes the checkpoint's back; a run with other options needs its own --out "
            f"(`--config FILE --out NEW_DIR`)")
    if not os.path.exists(path):
        raise RunError(f"{path} is missing: --resume continues the run as its checkpoint holds it, and {back}")
    try:
        written = validate(from_dict(read_file(path)))
    except ValueError as e:
        raise RunError(f"{path} differs from the run's checkpoint ({e}): --resume continues the run as its "
                       f"checkpoint holds it, and {back}") from None
    diff = differing(meta["run"], written, ignore=RESUMABLE)
    if diff:
        shown = ", ".join(f"{k}: checkpoint {a!r}, {CONFIG_FILE} {b!r}" for k, a, b in diff[:4])
        raise RunError(f"{path} differs from the run's checkpoint in {len(diff)} field(s) ({shown}"
                       f"{', ...' if len(diff) > 4 else ''}): --resume continues the run as its checkpoint holds it, "
                       f"and {back}")


def _writable_parent(path: str, field: str) -> None:
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise RunError(f"{field}={path!r} is invalid: {parent!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK) or not _can_create_in(parent):
        raise RunError(f"{field}={path!r} is invalid: nothing can be created under {parent!r} (read-only, no "
                       f"permission, or a kernel file system such as /proc or /sys); allowed a folder this user "
                       f"can write")


def _can_create_in(folder: str) -> bool:
    """Whether a folder can be made in `folder`: os.access answers yes for root under /proc and
    /sys, where every write then fails, so a probe is made and removed at once."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".commq-probe-", dir=folder))
    except OSError:
        return False
    return True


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


def _entries(path: str) -> list[str]:
    """What a folder holds, the lock of a command writing it aside."""
    return [n for n in os.listdir(path) if n != LOCK_FILE]


def plan_run_dir(run_dir: str, resume: bool, overwrite: bool, run: RunConfig | None = None,
                 locked: bool = False) -> None:
    """Every check of where a run will write, before anything is written; `run`: the run that
    would start (it says whether --resume would continue the run already there); `locked`: the
    caller holds the folder's lock."""
    if resume and overwrite:
        raise RunError("overwrite=True is invalid with resume=True: allowed one of them")
    if os.path.exists(run_dir) and not os.path.isdir(run_dir):
        raise RunError(f"out={run_dir!r} is invalid: it is a file, not a folder")
    if not locked:
        check_not_in_use(run_dir)
    if resume:
        if not os.path.isdir(os.path.join(run_dir, "latest")):
            raise RunError(f"--resume: no run to resume at {run_dir!r}")
        if not os.access(run_dir, os.W_OK | os.X_OK):
            raise RunError(f"out={run_dir!r} is invalid: the run folder is read-only")
        return
    exists = os.path.isdir(run_dir) and bool(_entries(run_dir))
    if os.path.isdir(run_dir) and not exists and not os.access(run_dir, os.W_OK | os.X_OK):
        raise RunError(f"out={run_dir!r} is invalid: the folder is read-only; allowed a folder this user can write")
    if exists and not overwrite:
        raise RunError(f"run directory {run_dir!r} already exists{_what_works(run_dir, run)}")
    if exists and not is_run_dir(run_dir):
        raise RunError(f"out={run_dir!r} is invalid with --overwrite: it is not a run directory (no latest/, "
                       f"{METRICS_FILE} or {CONFIG_FILE}); refusing to replace it")
    _writable_parent(run_dir, "out")


def _what_works(run_dir: str, run: RunConfig | None) -> str:
    """What to pass where a run directory is in the way: --resume only if it would be accepted."""
    other = "--out DIR for a new run or --overwrite to replace it"
    try:
        stored, _ = stored_run(run_dir)
    except (RunError, CheckpointError):
        return f" (with no checkpoint to resume): pass {other}"
    if run is None:
        return f": pass --resume to continue it, {other}"
    diff = differing(identity(stored), run, ignore=RESUMABLE)
    if not diff:
        return f" with the same options: pass --resume to continue it, {other}"
    if not differing(identity(stored), run.replace(**{"loop.steps": stored.loop.steps}), ignore=RESUMABLE):
        # other only in what loop.steps derives (the epsilon schedule): --resume --steps N lengthens it
        return (f" and holds this run at loop.steps {stored.loop.steps}: pass --resume --steps {run.loop.steps} to "
                f"continue it to {run.loop.steps} steps (with the run's own schedule), {other}")
    shown = ", ".join(f"{k} {a!r} there, {b!r} here" for k, a, b in diff[:3]) + (", ..." if len(diff) > 3 else "")
    return f" and holds a run with other options ({shown}): pass {other}"


def _staging_prefix(final: str, kind: str) -> str:
    """The name of the folder beside `final` that `RunDir` stages a replacing run in ("new") or
    `swap_in` moves the replaced run to ("old"), up to its random part."""
    return f".{os.path.basename(os.path.abspath(final))}.{kind}-"


def clear_stale_staging(run_dir: str) -> None:
    """Removes, saying so, what a killed `--overwrite` run left beside `run_dir`: its staging
    folder (`.NAME.new-*`, a run that never reached its first checkpoint), and the replaced run
    (`.NAME.old-*`) once `run_dir` holds the run that replaced it. The caller holds the run
    directory's lock, so no live command is writing them."""
    parent = os.path.dirname(os.path.abspath(run_dir))
    for name in sorted(os.listdir(parent)):
        path = os.path.join(parent, name)
        if not os.path.isdir(path):
            continue
        if name.startswith(_staging_prefix(run_dir, "new")):
            why = "the staging folder of an --overwrite run killed before its first checkpoint"
        elif name.startswith(_staging_prefix(run_dir, "old")) and is_run_dir(run_dir):
            why = "the run an --overwrite run replaced, left by a kill while it was being swapped in"
        else:
            continue
        shutil.rmtree(path, ignore_errors=True)
        print(f"note: removed {path!r}: {why}", file=sys.stderr)


def swap_in(staged: str, final: str) -> None:
    """Puts the folder `staged` at `final`, replacing what is there: the old folder is renamed
    aside first and removed only once the new one is in place, so no failure loses both."""
    if not os.path.exists(final):
        os.replace(staged, final)
        return
    old = tempfile.mkdtemp(prefix=_staging_prefix(final, "old"),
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

    def __init__(self, run_dir: str, replace: bool, lock: "RunLock | None" = None):
        self.final, self.lock = run_dir, lock
        self.replacing = replace and os.path.isdir(run_dir) and bool(_entries(run_dir))
        self.created = lock.created if lock is not None else not os.path.exists(run_dir)
        self.was_empty = os.path.isdir(run_dir) and not _entries(run_dir)
        self.saved = False
        if self.replacing:
            parent = os.path.dirname(os.path.abspath(run_dir))
            self.path = tempfile.mkdtemp(prefix=_staging_prefix(run_dir, "new"), dir=parent)
            os.chmod(self.path, 0o755)
        else:
            os.makedirs(run_dir, exist_ok=True)
            self.path = run_dir

    def commit(self) -> None:
        """Swaps the staged run in for the old one (once) and marks the run as saved: only then,
        so that a run stopped before the swap still removes its staging folder."""
        if self.replacing:
            if self.lock is not None:
                self.lock.also(self.path)  # the staged folder holds the lock once it is the run directory
            swap_in(self.path, self.final)
            self.path, self.replacing = self.final, False
        self.saved = True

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
