"""Validation of a whole run, before anything touches disk: each part's own fields, then what
spans parts, the scenario's layout (built by `layout`, which refuses one that does not fit), the
devices the worlds split over and the memory they need.
"""

from __future__ import annotations

import math

from commq_mjx import agents, layout
from commq_mjx.checks import check_part, require, within
from commq_mjx.config.parts import ControlConfig, ScenarioConfig
from commq_mjx.config.schema import PARTS, RunConfig


def check_control_against(control: ControlConfig, scenario: ScenarioConfig) -> None:
    """Pairs farther apart than the sensing range must be unable to touch within one step."""
    need = 2 * scenario.robot_radius + control.safety_margin + 2 * scenario.max_speed * scenario.decision_dt
    require(not control.safety_filter or control.sensing_range >= need, "sensing_range", control.sensing_range,
            f">= 2*robot_radius + safety_margin + 2*max_speed*decision_dt = {need:.3f}")


def validate(run: RunConfig, device_count: int | None = None, memory: tuple[int, str] | None = None) -> RunConfig:
    """Every check of a run, before anything touches disk: each part's fields (the scenario's
    layout right after the scenario's), then what spans parts. `device_count` (when given) checks
    that the worlds split over the devices, `memory` ((bytes, what they are),
    `commq_mjx.devices.memory`) that the run fits in them."""
    for name in PARTS:
        check_part(getattr(run, name), name)
        if name == "scenario":
            with within(name):
                layout.check_fits(run.scenario)
    check_control_against(run.control, run.scenario)
    loop = run.loop
    t = rollout_steps(run)
    require(loop.chunk % t == 0, "chunk", loop.chunk,
            f"a multiple of rollout_steps={t} (the learner updates once per rollout)")
    require(loop.steps % loop.chunk == 0, "steps", loop.steps, f"a multiple of chunk={loop.chunk}")
    require(loop.checkpoint_every % loop.chunk == 0, "checkpoint_every", loop.checkpoint_every,
            f"a multiple of chunk={loop.chunk}")
    require(loop.eval_every % loop.chunk == 0, "eval_every", loop.eval_every, f"0 or a multiple of chunk={loop.chunk}")
    require(loop.stop != "flat" or loop.eval_every > 0, "loop.stop", loop.stop,
            "'budget' when loop.eval_every is 0 (the flat rule reads the greedy evaluations)")
    if device_count is not None:
        per_seed_group = device_count // math.gcd(loop.num_seeds, device_count)
        require(loop.num_worlds % per_seed_group == 0, "num_worlds", loop.num_worlds,
                f"a multiple of {per_seed_group} (the {device_count} devices in use, split first over "
                f"the {loop.num_seeds} seeds)")
    if memory is not None:
        check_memory(run, *memory)
    return run


def rollout_steps(run: RunConfig) -> int:
    """T of the run: loop.rollout_steps, or its learner's default."""
    return run.loop.rollout_steps or agents.spec(run.learner.name).rollout_steps


# ----------------------------------------------------------------------------- device memory

# Bytes one world holds on the device while it trains, so that a run too large for its device is
# refused before it compiles: ~ MEMORY_MARGIN * (WORLD_BYTES_PER_ROBOT * N + WORLD_BYTES_PER_PAIR * N^2),
# plus DQN_BYTES_PER_WIDTH per robot per hidden unit beyond 128 + 128; fits to the compiled training
# chunk's bytes (the measurement and its breakdown: docs/BENCHMARKS.md "Memory per world").
WORLD_BYTES_PER_ROBOT = 9_300
WORLD_BYTES_PER_PAIR = 160
DQN_BYTES_PER_WIDTH = 18
MEMORY_MARGIN = 2.0
# An evaluation episode keeps, per step, its metrics (about 24 float32) and, for the figures,
# every robot's position and heading (3 float32); its measured outputs: docs/BENCHMARKS.md
# "Memory per world".
EPISODE_BYTES_PER_STEP = 4 * 24
# A rollout keeps, per robot and step, its observation before and after (2 x ~40 float32 with
# the community state), its state indices, action, reward, flags and the learner's extras.
ROLLOUT_BYTES_PER_ROBOT_STEP = 4 * 96
TRAJECTORY_BYTES_PER_ROBOT_STEP = 4 * 3


def world_bytes(run: RunConfig, rollout: bool = False) -> float:
    """Estimated device bytes of one training world (or evaluation episode, without its steps);
    `rollout`: with the T steps of experience a training world holds for its learner."""
    n = run.scenario.num_robots
    per_robot = WORLD_BYTES_PER_ROBOT
    part = getattr(run.learner, run.learner.name, None)
    hidden = getattr(part, "hidden", None)
    if hidden is not None:
        per_robot += DQN_BYTES_PER_WIDTH * max(0, sum(hidden) - 256)
    if rollout:  # the measured constants hold one step's transition already
        per_robot += ROLLOUT_BYTES_PER_ROBOT_STEP * (rollout_steps(run) - 1)
    return MEMORY_MARGIN * (per_robot * n + WORLD_BYTES_PER_PAIR * n * n)


def episode_bytes(run: RunConfig, trajectories: bool) -> float:
    """Estimated device bytes of one evaluation episode, its recorded steps included."""
    n, steps = run.scenario.num_robots, layout.episode_limit(run.scenario)
    per_step = EPISODE_BYTES_PER_STEP + (TRAJECTORY_BYTES_PER_ROBOT_STEP * n if trajectories else 0)
    return world_bytes(run) + MEMORY_MARGIN * steps * per_step


def _gib(x: float) -> str:
    return f"{x / 2**30:.3g} GiB"


def check_memory(run: RunConfig, limit: int, where: str) -> None:
    """Training's worlds x seeds x robots (and its greedy evaluations' episodes) within `limit` bytes."""
    loop = run.loop
    evals = loop.eval_episodes if loop.eval_every > 0 else 0
    need = loop.num_seeds * (loop.num_worlds * world_bytes(run, True) + evals * episode_bytes(run, False))
    if need > limit:
        fit = int(limit // (loop.num_seeds * world_bytes(run, True)))
        raise ValueError(
            f"loop.num_worlds x loop.num_seeds x scenario.num_robots = {loop.num_worlds} x {loop.num_seeds} x "
            f"{run.scenario.num_robots} is invalid: allowed what fits in the {_gib(limit)} of {where}; this run "
            f"needs about {_gib(need)} (at most about {fit} worlds of {run.scenario.num_robots} robots with "
            f"{loop.num_seeds} seed(s))")


def check_eval_memory(run: RunConfig, episodes: int, seeds: int, trajectories: bool, limit: int, where: str) -> None:
    """An evaluation's episodes x seeds x robots within `limit` bytes."""
    need = episodes * seeds * episode_bytes(run, trajectories)
    if need > limit:
        fit = int(limit // (seeds * episode_bytes(run, trajectories)))
        raise ValueError(
            f"episodes x seeds x scenario.num_robots = {episodes} x {seeds} x {run.scenario.num_robots} is invalid: "
            f"allowed what fits in the {_gib(limit)} of {where}; this evaluation needs about {_gib(need)} "
            f"(at most about {fit} episodes per seed{' with figures' if trajectories else ''})")

