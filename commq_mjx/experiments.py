"""Experiments as data: the comparison's arms, their groups and pairs, and the shipped presets.

An arm is a named set of dotted overrides of the run config. The paper's comparison is a pair
that differs only in the community state and reward; the control layer is a separate switch:

* learner-only pairs (`community`/`baseline`, `dqn`/`dqn-baseline`): control layer off;
* the paper's fair system pairs: `community-system` (community learner + formation term +
  safety filter with community priority + exchange) against `fair-baseline-system` (the
  independent learner under exactly that control layer), and the DQN pair likewise;
* the no-community-anywhere ablation `baseline-system` (the independent learner + the filter
  without community information: no exchange, hence no priority, no formation term);
* `controller`: the scripted goal-seeking policy under the full control layer, no learning.

A preset is a run config shipped as a YAML file in `commq_mjx/presets/` (`--config table1`).
"""

from __future__ import annotations

import os

# A run's control layer by default (`config.RunConfig.control`): the community system's.
FULL_CONTROL = {"formation_blend": 0.1, "safety_filter": True, "exchange": True}
CONTROL_OFF = {"control.formation_blend": 0.0, "control.safety_filter": False, "control.exchange": True}
# Blend 0.1: at 0.3 the formation term held communities at their start (10 seeds, CPU: arrival 0.008;
# 0.1: 0.26 with formation error below the baseline system's; docs/ABLATIONS.md).
COMMUNITY_SYSTEM = {f"control.{k}": v for k, v in FULL_CONTROL.items()}
BASELINE_SYSTEM = {"control.formation_blend": 0.0, "control.safety_filter": True, "control.exchange": False}
TABULAR = {"learner.name": "tabular"}
DQN = {"learner.name": "dqn"}
SCRIPTED = {"learner.name": "scripted"}
COMMUNITY = {"learner.state": "community"}
INDEPENDENT = {"learner.state": "independent"}

ARMS: dict[str, dict] = {
    "community": {**TABULAR, **COMMUNITY, **CONTROL_OFF},
    "baseline": {**TABULAR, **INDEPENDENT, **CONTROL_OFF},
    "dqn": {**DQN, **COMMUNITY, **CONTROL_OFF},
    "dqn-baseline": {**DQN, **INDEPENDENT, **CONTROL_OFF},
    "community-system": {**TABULAR, **COMMUNITY, **COMMUNITY_SYSTEM},
    "fair-baseline-system": {**TABULAR, **INDEPENDENT, **COMMUNITY_SYSTEM},
    "baseline-system": {**TABULAR, **INDEPENDENT, **BASELINE_SYSTEM},
    "dqn-system": {**DQN, **COMMUNITY, **COMMUNITY_SYSTEM},
    "dqn-fair-baseline-system": {**DQN, **INDEPENDENT, **COMMUNITY_SYSTEM},
    "dqn-baseline-system": {**DQN, **INDEPENDENT, **BASELINE_SYSTEM},
    "controller": {**SCRIPTED, **COMMUNITY, **COMMUNITY_SYSTEM},
}
GROUPS: dict[str, tuple[str, ...]] = {
    "learners": ("community", "baseline", "dqn", "dqn-baseline"),
    "full": ("controller", "community-system", "fair-baseline-system", "baseline-system", "dqn-system",
             "dqn-fair-baseline-system", "dqn-baseline-system"),
    "tabular": ("community", "baseline"),
    "deep": ("dqn", "dqn-baseline"),
    "tabular-systems": ("controller", "community-system", "fair-baseline-system", "baseline-system"),
    "deep-systems": ("controller", "dqn-system", "dqn-fair-baseline-system", "dqn-baseline-system"),
}
GROUPS["paper"] = GROUPS["full"] + GROUPS["learners"]
# (community-aware arm, its reference): tested metric by metric when both are compared.
PAIRS: tuple[tuple[str, str], ...] = (
    ("community", "baseline"), ("dqn", "dqn-baseline"),
    ("community-system", "fair-baseline-system"), ("dqn-system", "dqn-fair-baseline-system"),
    ("community-system", "baseline-system"), ("dqn-system", "dqn-baseline-system"),
    ("community-system", "controller"), ("dqn-system", "controller"),
)

# The --quick form of a comparison: a tiny world and budget (the command line can change any of it).
QUICK = {"scenario.name": "formation", "scenario.num_robots": 4, "scenario.num_communities": 2,
         "scenario.arena_size": 20.0, "scenario.region_half_size": 2.0, "scenario.episode_steps": 200,
         "loop.num_worlds": 16, "loop.steps": 600, "loop.chunk": 100, "loop.checkpoint_every": 600,
         "loop.eval_every": 200, "loop.eval_episodes": 4, "loop.num_seeds": 2}
# The full form's loop (the paper's experiment: 10 seeds, learning curves every 500 steps).
FULL_DEFAULTS = {"loop.num_seeds": 10, "loop.checkpoint_every": 8000, "loop.eval_every": 500}

PRESETS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "presets")


def presets() -> tuple[str, ...]:
    """The shipped presets' names."""
    return tuple(sorted(os.path.splitext(f)[0] for f in os.listdir(PRESETS_DIR) if f.endswith(".yaml")))


def preset_path(name: str) -> str | None:
    """The file of a shipped preset, or None when `name` is not one."""
    path = os.path.join(PRESETS_DIR, f"{name}.yaml")
    return path if os.path.isfile(path) else None


def fixed_policy_loop(run):
    """A run of a policy that learns nothing, cut to one chunk (its checkpoint and the one point of
    its flat learning curve): training it longer would only repeat the same episodes."""
    c = run.loop.chunk
    return run.replace(**{"loop.steps": c, "loop.checkpoint_every": c,
                          "loop.eval_every": c if run.loop.eval_every else 0})
