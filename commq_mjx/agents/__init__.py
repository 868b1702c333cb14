"""Learners, registered on two axes: the learner (`LEARNERS`) and the state it sees
(`config.STATES`: community or independent). A learner is one module with a
`make(learner_config, spec) -> Agent` factory (protocol in `agents.base`) plus one line in
`config.LEARNERS`; `register` adds one at run time (a test does). Importing this package imports
no learner.
"""

from __future__ import annotations

import importlib
from typing import Callable

# name -> "module:factory", imported when first used, and the familiar names of (learner, state
# it sees) pairs (`--agent NAME`): data of the config's schema, which checks a run's learner name
# against them without importing any learner.
from commq_mjx.config import AGENT_ALIASES as ALIASES
from commq_mjx.config import LEARNERS


def register(name: str, make: Callable) -> None:
    """Adds a learner: `make(learner_config, spec) -> agents.base.Agent`."""
    LEARNERS[name] = make


def factory(name: str) -> Callable:
    entry = LEARNERS[name]
    if isinstance(entry, str):
        module, attr = entry.split(":")
        entry = getattr(importlib.import_module(module), attr)
    return entry


def learns(name: str) -> bool:
    """False for a registered fixed policy (its module sets LEARNS = False)."""
    entry = LEARNERS[name]
    if isinstance(entry, str):
        return getattr(importlib.import_module(entry.split(":")[0]), "LEARNS", True)
    return getattr(entry, "learns", True)


def learning_aliases() -> tuple[str, ...]:
    """The aliases of learners that learn (a fixed policy has no update to train or time)."""
    return tuple(a for a, (name, _) in ALIASES.items() if learns(name))


def make_agent(learner, spec):
    """The Agent for a `config.LearnerConfig` acting in a world described by `spec`."""
    return factory(learner.name)(learner, spec)
