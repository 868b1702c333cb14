"""The lock of a run directory: one command at a time writes it.

RUN_DIR/.lock is flock'ed by the command writing the run for as long as it runs and holds its
pid, host and start, which a second writer is told in one line ("run directory ... is in use by
pid N (since ...)"). The kernel lets go of a flock when its process dies, so the file a killed
command leaves is recognised as stale and taken over with a note. Where the file system takes no
locks, the pid written in the file is all there is. Commands that only read (evaluation) take
no lock; `in_use` tells them who is writing.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time

LOCK_FILE = ".lock"


class RunError(RuntimeError):
    """A run cannot start or be read: the message says why and what to pass (`runs` re-exports it)."""


class RunLock:
    """The lock of a run directory: RUN_DIR/.lock, flock'ed by the one command writing the run
    for as long as it runs, holding its pid, host and start for the message a second writer gets.
    The kernel lets go of a flock when its process dies, so the file a killed command leaves is
    stale, not held: the next command takes it over and says so."""

    def __init__(self, run_dir: str):
        self.run_dir = run_dir
        self.made = _missing(run_dir)  # the folder and the parents it lacks: this command's to remove
        self.created = bool(self.made)
        self._fds: list[int] = []

    def acquire(self) -> "RunLock":
        """Takes the lock (making the folder); RunError naming the holder if another command has it."""
        os.makedirs(self.run_dir, exist_ok=True)
        self._fds.append(_take(self.run_dir))
        return self

    def also(self, folder: str) -> None:
        """Locks `folder` too: a staged run that is about to replace the run directory."""
        self._fds.append(_take(folder))

    def release(self) -> None:
        """Removes the lock file (where it is still this lock's) and then lets go; removes the
        folder if the lock made it and nothing else was written there."""
        path = os.path.join(self.run_dir, LOCK_FILE)
        try:
            mine = os.stat(path).st_ino in {os.fstat(fd).st_ino for fd in self._fds}
        except OSError:
            mine = False
        if mine:
            os.remove(path)  # before the flock goes: a command that opened it now finds it unlinked
        for fd in self._fds:
            os.close(fd)
        self._fds = []
        for folder in self.made:  # the run folder first, then the parents made for it
            if os.path.isdir(folder):
                if os.listdir(folder):
                    break
                os.rmdir(folder)

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _missing(folder: str) -> list[str]:
    """`folder` and each parent of it that does not exist yet, innermost first."""
    out, p = [], os.path.abspath(folder)
    while not os.path.exists(p):
        out.append(p)
        p = os.path.dirname(p)
    return out


def _take(folder: str) -> int:
    path = os.path.join(folder, LOCK_FILE)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            had = _flock(fd, fcntl.LOCK_EX)
            if had is False:
                raise _in_use(folder, _holder_info(fd))
            if had is None:  # no locks on this file system: the pid in the file is all there is
                old = _holder_info(fd)
                if old.get("pid") is not None and old.get("pid") != os.getpid() and _alive(old):
                    raise _in_use(folder, old)
                print(f"note: {path}: this file system takes no locks, so only the pid written there keeps a second "
                      f"command out", file=sys.stderr)
            if os.path.exists(path) and os.stat(path).st_ino == os.fstat(fd).st_ino:
                break  # else the holder removed the file between our open and our flock: open the new one
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    old = _holder_info(fd)
    if old.get("pid") is not None:
        gone = "is no longer running" if not _alive(old) else "no longer holds it"
        print(f"note: took over the lock of {folder!r} left by {describe_holder(old)}, which {gone}",
              file=sys.stderr)
    mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                       "since": time.strftime("%Y-%m-%d %H:%M:%S"), "command": " ".join(sys.argv)})
    os.ftruncate(fd, 0)
    os.pwrite(fd, (mine + "\n").encode(), 0)
    return fd


def _flock(fd: int, how: int) -> bool | None:
    """Whether the flock was had, trying for a moment (a probe, `in_use`, holds it for
    microseconds); None where the file system takes no locks."""
    for _ in range(5):
        try:
            fcntl.flock(fd, how | fcntl.LOCK_NB)
            return True
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return None
        time.sleep(0.05)
    return False


def _in_use(folder: str, holder: dict) -> RunError:
    return RunError(f"run directory {folder!r} is in use by {describe_holder(holder)}: wait for it to end, or "
                    f"pass another --out")


def _holder_info(fd: int) -> dict:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _alive(info: dict) -> bool:
    if info.get("host") != socket.gethostname():
        return True  # another machine's process: it cannot be asked
    try:
        os.kill(int(info["pid"]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    except (TypeError, ValueError, KeyError):
        return False
    return True


def describe_holder(info: dict) -> str:
    """pid N[ on HOST][ (since ...)]: the holder, as the messages name it."""
    host = info.get("host")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    since = f" (since {info['since']})" if info.get("since") else ""
    return f"pid {info.get('pid', '?')}{where}{since}"


def in_use(run_dir: str) -> dict | None:
    """The holder of the run directory's lock (pid, host, since), or None when no command holds
    it; writes nothing."""
    path = os.path.join(run_dir, LOCK_FILE)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        had = _flock(fd, fcntl.LOCK_SH)
        if had:
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        info = _holder_info(fd)
        if had is None:  # no locks here: what the file says
            return info if info.get("pid") is not None and _alive(info) else None
        return info
    finally:
        os.close(fd)


def check_not_in_use(run_dir: str) -> None:
    """RunError naming the command that holds the run directory, if one does."""
    holder = in_use(run_dir)
    if holder is not None:
        raise _in_use(run_dir, holder)
