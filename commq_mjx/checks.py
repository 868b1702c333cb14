"""How a config part checks itself: a frozen dataclass that runs its own field checks when it is
built, unless a CLI defers them, and the one-line error every failed check raises:

    num_robots=1 is invalid: allowed an integer in [max(2, num_communities=3), 100000]

Imports nothing of the project, so that the config schema and the learners, which declare their own
config parts, stand on it alone.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from typing import Any

import tyro


def short(*flags: str):
    """A short CLI alias for a nested field (e.g. --num-robots for --scenario.num-robots)."""
    return tyro.conf.arg(aliases=flags)


def fail(field: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{field}={value!r} is invalid: allowed {allowed}")


def require(ok: bool, field: str, value: Any, allowed: str) -> None:
    if not ok:
        fail(field, value, allowed)


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def is_integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# Checks are deferred while a CLI builds the configs, so that `validate` reports the first bad
# value in one line (tyro would wrap a constructor's ValueError in a box of its own).
_DEFER = contextvars.ContextVar("commq_defer_checks", default=False)


@contextlib.contextmanager
def deferred_checks():
    token = _DEFER.set(True)
    try:
        yield
    finally:
        _DEFER.reset(token)


class Part:
    """A frozen config part: `_normalize` fills derived defaults, `_check` validates the part's
    own fields; both run on construction (the check is deferred inside `deferred_checks`)."""

    def __post_init__(self):
        self._normalize()
        object.__setattr__(self, "_checked", False)
        if not _DEFER.get():
            self.check()

    def _normalize(self) -> None:
        pass

    def _check(self) -> None:
        pass

    def check(self) -> None:
        if not self.__dict__.get("_checked"):
            self._check()
            object.__setattr__(self, "_checked", True)


@contextlib.contextmanager
def within(name: str):
    """A failed check inside names its field with the part's name (scenario.num_robots=...)."""
    try:
        yield
    except ValueError as e:
        raise ValueError(f"{name}.{e}") from None


def check_part(part: Part, name: str) -> None:
    with within(name):
        part.check()


def one_of(part, name: str, allowed: tuple) -> None:
    v = getattr(part, name)
    require(v in allowed, name, v, f"one of {allowed}")


def positive(part, names):
    for name in names:
        v = getattr(part, name)
        require(is_number(v) and v > 0, name, v, "a finite number > 0")


def nonnegative(part, names):
    for name in names:
        v = getattr(part, name)
        require(is_number(v) and v >= 0, name, v, "a finite number >= 0")


def counts(part, names, low=1):
    for name in names:
        v = getattr(part, name)
        require(is_integer(v) and v >= low, name, v, f"an integer >= {low}")


def unit(part, names, lo_open=False, hi_open=False):
    for name in names:
        v = getattr(part, name)
        ok = is_number(v) and (v > 0 if lo_open else v >= 0) and (v < 1 if hi_open else v <= 1)
        require(ok, name, v, f"in {'(' if lo_open else '['}0, 1{')' if hi_open else ']'}")


def flags(part, names):
    for name in names:
        require(isinstance(getattr(part, name), bool), name, getattr(part, name), "True or False")


def widths(part, name="hidden"):
    v = getattr(part, name)
    require(len(v) >= 1 and all(is_integer(h) and h >= 1 for h in v), name, v, "one or more positive layer widths")


def count_or_none(part, name, none_means):
    v = getattr(part, name)
    require(v is None or (is_integer(v) and v >= 1), name, v, f"None ({none_means}) or an integer >= 1")
