"""JAX's persistent compilation cache for the commands: where it lives, and turning it on (a
folder that cannot be written turns it off, said once)."""

from __future__ import annotations

import errno
import os
import sys

import jax

CACHE_ENV = "COMMQ_COMPILE_CACHE"  # a folder, or "off"


def compilation_cache_dir() -> str | None:
    """Where the commands keep JAX's persistent compilation cache: $COMMQ_COMPILE_CACHE, else
    $JAX_COMPILATION_CACHE_DIR, else ~/.cache/commq_mjx/jax; None when $COMMQ_COMPILE_CACHE=off."""
    mine = os.environ.get(CACHE_ENV)
    if mine is not None and mine.lower() in ("off", "0", "none", ""):
        return None
    return mine or os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "commq_mjx", "jax")


def enable_compilation_cache() -> str | None:
    """Turns JAX's persistent compilation cache on (a second run of the same shapes loads its
    programs instead of compiling them: the training chunk alone takes tens of seconds to
    compile; docs/BENCHMARKS.md, "Speed notes behind the code"). A
    folder that cannot be written turns it off, said once in one line: JAX would warn at every
    program instead (and call a failed write a failed read)."""
    path = compilation_cache_dir()
    if path is None:
        return None
    why = _unwritable(path)
    if why is not None:
        jax.config.update("jax_compilation_cache_dir", None)  # also where it came from JAX's own variable
        if not _CACHE_REPORTED:
            _CACHE_REPORTED.append(path)
            mine = os.environ.get(CACHE_ENV)
            where = (f"{CACHE_ENV}={path}" if mine else f"JAX_COMPILATION_CACHE_DIR={path}"
                     if os.environ.get("JAX_COMPILATION_CACHE_DIR") else f"the default folder {path}")
            print(f"compile cache off: {where} is not writable ({why}); set {'it' if mine else CACHE_ENV} to a "
                  f"writable folder or 'off'", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)  # small programs too: start-up is many of them
    return path


_CACHE_REPORTED: list[str] = []


def _unwritable(path: str) -> str | None:
    """Why the folder `path` could not be made or written in; None if it can. Nothing is made
    here (JAX makes the folder at its first compilation), so a command refused for bad input
    or asked for --help touches no disk."""
    p = os.path.abspath(path)
    if os.path.exists(p) and not os.path.isdir(p):
        return "it is a file"
    while not os.path.exists(p):  # the nearest folder that exists is where it would be made
        p = os.path.dirname(p)
    if not os.path.isdir(p):
        return os.strerror(errno.ENOTDIR)
    if os.statvfs(p).f_flag & os.ST_RDONLY:
        return os.strerror(errno.EROFS)
    if not os.access(p, os.W_OK | os.X_OK):
        return os.strerror(errno.EACCES)
    return None
