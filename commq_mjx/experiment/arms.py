"""Experiments as data: the comparison's arms, their groups and pairs.

An arm is a named set of dotted overrides of the run config. The paper's comparison is a pair
that differs only in the community state and reward; the control layer is a separate switch:

* learner-only pairs (`community`/`baseline`, `dqn`/`dqn-baseline`): control layer off;
* the paper's fair system pairs: `community-system` (community learner + formation term +
  safety filter with community priority + exchange) against `fair-baseline-system` (the
  independent learner under exactly that control layer), and the DQN pair likewise;
* the no-community-anywhere ablation `baseline-system` (the independent learner + the filter
  without community information: no exchange, hence no priority, no formation term);
* `controller`: the scripted goal-seeking policy under the full control layer, no learning.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from commq_mjx import agents
from commq_mjx.agents.base import DEFAULT_MAX_STEPS
from commq_mjx.config.schema import FULL_CONTROL

CONTROL_OFF = {"control.formation_blend": 0.0, "control.safety_filter": False, "control.exchange": True}
# Blend 0.1: at 0.3 the formation term held communities at their start, where 0.1 moves and keeps a
# formation advantage (the 10-seed CPU ablation: docs/ABLATIONS.md, "The formation term in the full system").
COMMUNITY_SYSTEM = {f"control.{k}": v for k, v in FULL_CONTROL.items()}
BASELINE_SYSTEM = {"control.formation_blend": 0.0, "control.safety_filter": True, "control.exchange": False}
COMMUNITY = {"learner.state": "community"}
INDEPENDENT = {"learner.state": "independent"}


def family_arms(spec, stem: str, extra: dict) -> dict[str, dict]:
    """The arms of one family of a learner (`LearnerSpec.arms`): a learner's five (the two
    learner-only ones, its system, its fair baseline system and its baseline system), a fixed
    policy's one (its system)."""
    base = {"learner.name": spec.name, **extra}
    if not spec.learns:
        return {stem: {**base, **COMMUNITY, **COMMUNITY_SYSTEM}}
    named = lambda x: f"{stem}-{x}" if stem else x
    aware = stem or "community"
    return {aware: {**base, **COMMUNITY, **CONTROL_OFF},
            named("baseline"): {**base, **INDEPENDENT, **CONTROL_OFF},
            f"{aware}-system": {**base, **COMMUNITY, **COMMUNITY_SYSTEM},
            named("fair-baseline-system"): {**base, **INDEPENDENT, **COMMUNITY_SYSTEM},
            named("baseline-system"): {**base, **INDEPENDENT, **BASELINE_SYSTEM}}


# The groups of the families that had theirs before rollouts: (learner-only, systems).
LEGACY_GROUPS = {"": ("tabular", "tabular-systems"), "dqn": ("deep", "deep-systems")}


def _families():
    """(spec, stem, arms) of every arm family, in registration order."""
    return [(spec, stem, family_arms(spec, stem, extra)) for spec in agents.SPECS.values()
            for stem, extra in spec.arms.items()]


def _make():
    arms, groups, learners, systems, pairs = {}, {}, [], [], {k: [] for k in ("learner", "fair", "bare", "ref")}
    fixed = [next(iter(a)) for s, _, a in _families() if not s.learns]
    for spec, stem, fam in _families():
        arms.update(fam)
        if not spec.learns:
            continue
        names = list(fam)  # aware, baseline, system, fair baseline system, baseline system
        learners += names[:2]
        systems += names[2:]
        learner_group, system_group = LEGACY_GROUPS.get(stem, (f"{stem}-learners", f"{stem}-systems"))
        groups[learner_group] = tuple(names[:2])
        groups[system_group] = tuple(fixed + names[2:])
        pairs["learner"].append((names[0], names[1]))
        pairs["fair"].append((names[2], names[3]))
        pairs["bare"].append((names[2], names[4]))
        pairs["ref"] += [(names[2], f) for f in fixed]
    groups = {"learners": tuple(learners), "full": tuple(fixed + systems), **groups}
    groups["paper"] = groups["full"] + groups["learners"]
    cross = [(a, b) for spec in agents.SPECS.values() for a, b in spec.pairs if a in arms and b in arms]
    return arms, groups, tuple(pairs["learner"] + pairs["fair"] + pairs["bare"] + pairs["ref"] + cross)


# Arms, their groups and the pairs tested, from the learners' declarations.
ARMS, GROUPS, PAIRS = _make()
# Every built-in arm's family (`arm_family`).
FAMILY = {arm: stem or spec.name for spec, stem, fam in _families() for arm in fam}

# The --quick form of a comparison: a tiny world and budget (the command line can change any of it).
QUICK = {"scenario.name": "formation", "scenario.num_robots": 4, "scenario.num_communities": 2,
         "scenario.arena_size": 20.0, "scenario.region_half_size": 2.0, "scenario.episode_steps": 200,
         "loop.num_worlds": 16, "loop.steps": 600, "loop.chunk": 100, "loop.checkpoint_every": 600,
         "loop.eval_every": 200, "loop.eval_episodes": 4, "loop.num_seeds": 2}
# The --quick form's default arms and greedy episodes per seed: the controller and a learner's fair
# system pair, both of which learn at this size: IPPO's, where PQN's did not learn (16 worlds x 600
# steps is too little data for it; the CPU results and times: docs/GUIDE.md, "Comparison").
QUICK_ARMS = ("controller", "ippo-system", "ippo-fair-baseline-system")
QUICK_EPISODES = 4
# The full form's loop (the paper's experiment: 10 seeds, learning curves every 500 steps, each arm
# stopped once every seed's greedy success has flattened, at most at its budget).
FULL_DEFAULTS = {"loop.num_seeds": 10, "loop.checkpoint_every": 8000, "loop.eval_every": 500, "loop.stop": "flat"}

# ----------------------------------------------------------------------------- the paper's experiment
# Training steps of an arm of the paper's experiment: its learner's declared budget for the arm's
# family (`LearnerSpec.max_steps`, each set from a committed curve named in the learner's module);
# the experiment's loop.stop flat may end an arm before it. A system and its fair baseline are of
# one family, so they always get the same budget.
STEPS = {stem or spec.name: spec.max_steps.get(stem, DEFAULT_MAX_STEPS) for spec in agents.SPECS.values()
         for stem in spec.arms if spec.learns}
DEFAULT_STEPS = DEFAULT_MAX_STEPS


def arm_family(name: str) -> str | None:
    """The family of a built-in arm: its learner's arm stem ("qlambda", "dqn", "controller"), or
    the learner's name where the stem is "" (the paper's table: "tabular"); None for an arm that
    is not built in."""
    return FAMILY.get(name)


def arm_steps(name: str) -> int:
    """The training steps of a built-in arm in the paper's experiment (`STEPS`)."""
    return STEPS.get(arm_family(name), DEFAULT_STEPS)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A whole experiment as device calls plan it (`eval.compare --plan`): the settings in
    priority order, where the learner-only arms run, the loop of every arm, and which setting's
    policies are evaluated on the variations of `generalise` without retraining."""

    settings: tuple[tuple[int, int, float], ...]
    learner_only_at: tuple[tuple[int, int, float], ...]
    generalise_from: Optional[tuple[int, int, float]]
    generalise: dict
    num_seeds: int = 10
    # the cheapest count that reaches the largest's success (`bench worlds`, docs/BENCHMARKS.md
    # "Worlds per seed")
    num_worlds: int = 512
    episodes: int = 64


# Held-out variations of a trained world (dotted overrides of scenario and community, which
# evaluation may change): other scenarios, another Table 1 setting, a larger world, and the
# communities detected on the radio graph instead of the assigned ones.
GENERALISE = {
    "dense": {"scenario.name": "dense"},
    "formation": {"scenario.name": "formation"},
    "n30-k3": {"scenario.num_robots": 30, "scenario.num_communities": 3, "community.lam": 0.4},
    "n60-k6": {"scenario.num_robots": 60, "scenario.num_communities": 6},
    "detected": {"community.label_source": "detected"},
}

# The paper's experiment: Table 1's three settings, hardest first; the learner-only arms (no
# control layer, where the collision claim can show) at 40/5; the 40/5 policies generalised.
EXPERIMENTS = {
    "paper": Experiment(settings=((40, 5, 0.6), (30, 3, 0.4), (20, 3, 0.3)), learner_only_at=((40, 5, 0.6),),
                        generalise_from=(40, 5, 0.6), generalise=GENERALISE),
}

# The paper's four claims for the community-aware learner against its baseline, each read from
# one metric of the table (its direction is the metric's higher_is_better).
CLAIMS = (("formation deviation", "formation_error"), ("collision events", "collision_events"),
          ("inter-community conflicts", "conflict_rate"), ("convergence", "steps_to_convergence_success"))


def claim_pairs() -> dict[tuple[str, str], str]:
    """(community-aware arm, its baseline) -> the learner family's stem, for the pairs the claims
    are tested on: each learner's fair system pair and its learner-only pair."""
    out = {}
    for spec, stem, fam in _families():
        if spec.learns:
            names = list(fam)
            out[(names[2], names[3])] = stem or spec.name
            out[(names[0], names[1])] = stem or spec.name
    return out


def fixed_policy_loop(run):
    """A run of a policy that learns nothing, cut to one chunk (its checkpoint and the one point of
    its flat learning curve): training it longer would only repeat the same episodes."""
    c = run.loop.chunk
    return run.replace(**{"loop.steps": c, "loop.checkpoint_every": c,
                          "loop.eval_every": c if run.loop.eval_every else 0})


def family_names() -> list[tuple[bool, list[str]]]:
    """(learns, arm names) of every arm family in registration order: a learner's five (aware,
    baseline, system, fair baseline system, baseline system), a fixed policy's one."""
    return [(spec.learns, list(fam)) for spec, _, fam in _families()]
