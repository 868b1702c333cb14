"""Learners, registered on two axes: the learner (`SPECS`) and the state it sees (community or
independent). Each learner declares itself in its own module as a `LearnerSpec` (names and
aliases, config part, per-step needs, rollout length, whether it learns); the config, the loop
and the experiments read these declarations. Adding a learner is its module and one entry in
`MODULES`, or, from another package, its module named under the entry-point group
`commq_mjx.learners` (read when this package is imported, so its config part joins the learner
config); `register` adds one without a config part at run time.
"""

from __future__ import annotations

import importlib.metadata

from commq_mjx.agents import dqn, ippo, pqn, scripted, tabular
from commq_mjx.agents.base import LearnerSpec

MODULES = (tabular, dqn, scripted, pqn, ippo)  # the registration: one entry per learner module
# Learners of other packages: entry points naming a module that has a SPEC, or the spec itself.
PLUGINS = tuple(getattr(obj, "SPEC", obj) for obj in
                (ep.load() for ep in importlib.metadata.entry_points(group="commq_mjx.learners")))

SPECS: dict[str, LearnerSpec] = {s.name: s for s in tuple(m.SPEC for m in MODULES) + PLUGINS}


def aliases() -> dict[str, tuple[str, str]]:
    """--agent NAME -> (learner, state it sees), over every registered learner."""
    return {alias: (s.name, state) for s in SPECS.values() for alias, state in s.aliases.items()}


def register(spec: LearnerSpec) -> None:
    """Adds a learner at run time: one without a config part of its own (the learner config was
    made of the registered parts when `commq_mjx.config` was imported)."""
    if spec.config is not None:
        raise ValueError(f"learner {spec.name!r} has a config part: register its module under the entry-point "
                         f"group 'commq_mjx.learners' instead")
    if spec.name in SPECS:
        raise ValueError(f"learner {spec.name!r} is already registered")
    taken = set(aliases()) & set(spec.aliases)
    if taken:
        raise ValueError(f"aliases {sorted(taken)} of learner {spec.name!r} are already taken")
    SPECS[spec.name] = spec


def unregister(name: str) -> None:
    SPECS.pop(name)


def spec(name: str) -> LearnerSpec:
    return SPECS[name]


def learns(name: str) -> bool:
    """False for a registered fixed policy."""
    return SPECS[name].learns


def learning_aliases() -> tuple[str, ...]:
    """The aliases of learners that learn (a fixed policy has no update to train or time)."""
    return tuple(a for a, (name, _) in aliases().items() if learns(name))


def make_agent(learner, shape):
    """The Agent for a `config.LearnerConfig` (of a resolved run: `config.resolve`) acting in a
    world described by `shape`; a trace decay left None takes the learner's default."""
    spec = SPECS[learner.name]
    return spec.make(spec.fill(learner), shape)
