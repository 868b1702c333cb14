"""Learners, registered on two axes: the learner (`SPECS`) and the state it sees (community or
independent). Each learner declares itself in its own module as a `LearnerSpec` (names and
aliases, config part, per-step needs, rollout length, whether it learns); the config, the loop
and the experiments read these declarations. Adding a learner is its module and one entry in
`MODULES`; `register` adds one at run time (a test does).
"""

from __future__ import annotations

import dataclasses

from commq_mjx.agents import dqn, ippo, pqn, scripted, tabular
from commq_mjx.agents.base import LearnerSpec

MODULES = (tabular, dqn, scripted, pqn, ippo)  # the registration: one entry per learner module

SPECS: dict[str, LearnerSpec] = {m.SPEC.name: m.SPEC for m in MODULES}


def aliases() -> dict[str, tuple[str, str]]:
    """--agent NAME -> (learner, state it sees), over every registered learner."""
    return {alias: (s.name, state) for s in SPECS.values() for alias, state in s.aliases.items()}


def register(spec: LearnerSpec) -> None:
    """Adds a learner at run time. Its config part, if it has one, must already be a part of the
    learner config (the schema reads `MODULES` when it is imported)."""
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


def make_agent(learner, env_spec):
    """The Agent for a `config.LearnerConfig` (of a resolved run: `config.resolve`) acting in a
    world described by `env_spec`; a trace decay left None takes the learner's default."""
    spec = SPECS[learner.name]
    if learner.td_lambda is None:
        learner = dataclasses.replace(learner, td_lambda=float(spec.td_lambda))
    return spec.make(learner, env_spec)
