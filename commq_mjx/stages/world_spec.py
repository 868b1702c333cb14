"""What every stage of one world reads and none changes (`WorldSpec`), built once from the run's
config parts: the parts themselves, the sizes and weights that follow from them, where the
world looks for pairs and the task's fixed places."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import control as ctl_lib
from commq_mjx import layout, neighbors
from commq_mjx.config import CommunityConfig, ControlConfig, DiscretizerConfig, LearnerConfig, ScenarioConfig


class Variant(NamedTuple):
    """What the arms of one fused program may differ in, as data of each world (`env.reset`):
    the arms of a learner family at one setting share every shape, so they run as lanes of one
    program, each lane with its own variant."""

    community: jax.Array  # () bool: the robots see x̄_c(i) (else zeros in its place)
    lam: jax.Array  # () float32: the weight of r_com (0 where the community reward is off)
    blend: jax.Array  # () float32: the formation term's beta (0: off; `drive.decide`)
    keep: jax.Array  # () float32: 1 - beta, rounded once from the config's float as an arm alone rounds it
    exchange: jax.Array  # () bool: communities exchange aggregates over bridges (`sensing.exchange`)


def reward_weight(community: CommunityConfig, learner: LearnerConfig) -> float:
    """lambda of Formula 2 for a learner seeing `learner.state` (0 where r_com is off)."""
    return float(community.lam) if community.adds_community_reward(learner.state) else 0.0


def variant_of(community: CommunityConfig, learner: LearnerConfig, control: ControlConfig) -> Variant:
    """The variant of an arm's config parts."""
    return Variant(community=jnp.asarray(learner.state == "community"),
                   lam=jnp.float32(reward_weight(community, learner)),
                   blend=jnp.float32(control.formation_blend), keep=jnp.float32(1.0 - control.formation_blend),
                   exchange=jnp.asarray(bool(control.exchange)))


def fused_control(controls: list[ControlConfig]) -> ControlConfig:
    """The control part of the env that runs arms of these control parts as one program: each
    per-lane switch (`Variant.blend`, `Variant.exchange`) on where any arm's is (its code is in
    the program; each lane selects by its own variant), everything else the arms' common value."""
    first = controls[0]
    return dataclasses.replace(first, formation_blend=max(c.formation_blend for c in controls),
                               exchange=any(c.exchange for c in controls))


class Places(NamedTuple):
    """The task's fixed places (host-built once)."""

    cells: jax.Array  # (K, C, 2) each task community's placement cells, zero padded
    cell_count: jax.Array  # (K,) its real cells
    task_labels: jax.Array  # (N,) the task community of each robot
    goals: jax.Array  # (N, 2) goal places by robot index
    members: jax.Array  # (K, n) robot indices of each task community, -1 padded
    travel_heading: jax.Array  # (K,) each task community's direction from deployment to goal


def places(cfg: ScenarioConfig) -> Places:
    """The `Places` of a scenario."""
    lay = layout.scenario_layout(cfg)
    cells = layout.placement_cells(cfg, lay)
    width = max(len(c) for c in cells)
    sizes = cfg.community_sizes
    members = -np.ones((cfg.num_communities, max(sizes)), np.int32)
    for k, start in enumerate(np.cumsum((0,) + sizes[:-1])):
        members[k, :sizes[k]] = np.arange(start, start + sizes[k])
    return Places(cells=jnp.asarray(np.stack([np.pad(c, ((0, width - len(c)), (0, 0))) for c in cells]), jnp.float32),
                  cell_count=jnp.asarray([len(c) for c in cells]), task_labels=jnp.asarray(cfg.assigned_labels),
                  goals=jnp.asarray(layout.goal_places(cfg, lay), jnp.float32), members=jnp.asarray(members),
                  travel_heading=jnp.asarray(lay.travel_heading, jnp.float32))


def neighbourhood(cfg: ScenarioConfig, ctl: ControlConfig) -> neighbors.Neighbourhood:
    """Where the world looks for pairs: each grid cell is at least as wide as the longest range
    its pairs are read at, so no pair in range is missed while no cell overflows."""
    if cfg.neighbor_structure == "all_pairs":
        return neighbors.Neighbourhood()
    r = cfg.robot_radius
    near = [2 * r, cfg.safety_distance]
    if ctl.safety_filter:  # pairs beyond the filter's reach can never bind it
        near.append(ctl_lib.filter_reach(dt=cfg.decision_dt, robot_radius=r, margin=ctl.safety_margin,
                                         barrier_rate=ctl.barrier_rate, yield_share=ctl.yield_share,
                                         max_speed=cfg.max_speed, sensing_range=ctl.sensing_range))
        if ctl.steer_gain > 0:
            near.append(ctl.steer_range + 2 * r)
    if ctl.formation_blend > 0 and ctl.formation_repulsion > 0:
        near.append(ctl.repulsion_range + 2 * r)
    far = max(cfg.comm_range, *near)
    return neighbors.Neighbourhood(neighbors.Grid.covering(cfg.arena, max(near), cfg.grid_near_capacity),
                                   neighbors.Grid.covering(cfg.arena, far, cfg.grid_cell_capacity))


@dataclasses.dataclass(frozen=True, eq=False)
class WorldSpec:
    """The static side of one world, as every stage reads it."""

    scenario: ScenarioConfig
    community: CommunityConfig
    control: ControlConfig
    discretizer: DiscretizerConfig
    learner: LearnerConfig  # its state (what the robots see) and gamma (the formation shaping's)
    num_labels: int  # S: the task's communities, or N when communities are detected
    lam: float  # the weight of r_com (0 where the community reward is off)
    episode_steps: int  # the time limit in decisions
    neighbourhood: neighbors.Neighbourhood
    places: Places

    @classmethod
    def build(cls, scenario: ScenarioConfig, community: CommunityConfig, control: ControlConfig,
              discretizer: DiscretizerConfig, learner: LearnerConfig) -> "WorldSpec":
        assigned = community.label_source == "assigned"
        lam = reward_weight(community, learner)
        return cls(scenario=scenario, community=community, control=control, discretizer=discretizer, learner=learner,
                   num_labels=scenario.num_communities if assigned else scenario.num_robots, lam=lam,
                   episode_steps=layout.episode_limit(scenario), neighbourhood=neighbourhood(scenario, control),
                   places=places(scenario))

    def default_variant(self) -> Variant:
        """The variant of this spec's own config."""
        return variant_of(self.community, self.learner, self.control)

    @property
    def num_robots(self) -> int:
        return self.scenario.num_robots

    @property
    def community_state(self) -> bool:
        """The robots see s_i = [x_i, x̄_c(i)] (else x_i only)."""
        return self.learner.state == "community"

    @property
    def gamma(self) -> float:
        """The learner's discount, the one the formation shaping uses."""
        return float(self.learner.gamma)

    @property
    def assigned(self) -> bool:
        """Communities are the task's (else detected)."""
        return self.community.label_source == "assigned"
