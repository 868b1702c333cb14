"""The multi-robot world as a Brax `Env` whose pipeline_state is an `mjx.Data`, for ONE world.

Batching is `jax.vmap` (or Brax's `VmapWrapper`). Brax's wrappers need a scalar reward and done
per world, so `state.reward` is the mean over robots; everything per robot is in the typed
`World` at `state.info["world"]` (the per-robot rewards the learners use are
`World.robot_reward` (N,), the tabular state indices `World.state_index`).

A step is a composition of named pure stages over that state:

    commands -> physics -> kinematics -> graph and communities -> exchange
             -> percepts and features -> reward -> episode and metrics

Each stage hands the next a named struct (`Commands`, `Sensed`, `Observed`, ...). Actions are
int32 (N,) indices into `control.action_table` or float (N, 2) (v, omega) commands. The env of a
run is built by `env_from_run`. Importing this module registers the env with Brax as `commq_nav`.
"""

from __future__ import annotations

from commq_mjx._mjx import mjx  # first: quiets MJX's import
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax import envs as _brax_envs
from brax.envs.base import Env, State
from flax import struct

from commq_mjx import assignment, control, features, geometry, layout, metrics, neighbors, network, reward, scene
from commq_mjx.config import (STATES, CommunityConfig, ControlConfig, DiscretizerConfig, LearnerConfig, RunConfig,
                              ScenarioConfig, check_control_against, split_overrides)

ENV_NAME = "commq_nav"
CONTACT_TOL = 0.01  # metres: a gap below this counts as touching
# The physics state a step needs; mjx.step recomputes everything else in mjx.Data from it.
_DATA_KEEP = ("time", "qpos", "qvel", "qacc_warmstart", "ctrl")  # act is empty: no activations


def _wrap(a: jax.Array) -> jax.Array:
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


@struct.dataclass
class Surfaces:
    """The walls and obstacles as the safety filter reads them, (N, 4 + M, ...): the unit normal
    from each surface toward the robot and the robot's surface gap to it. The percepts compute
    them at the step's new positions and the world keeps them, so the next step's filter, at the
    same positions, does not compute them again."""

    normal: jax.Array  # (N, 4 + M, 2)
    gap: jax.Array  # (N, 4 + M) centre distance minus the robot radius


@struct.dataclass
class World:
    """Everything one world keeps between steps; robots on the leading axis (N, ...), community
    ids in [0, S) with S = num_labels."""

    # fixed for the episode
    goal: jax.Array  # (N, 2)
    task_labels: jax.Array  # (N,) the communities the task assigns
    rank: jax.Array  # (N,) each robot's place number in its community's formation
    start_pos: jax.Array  # (N, 2)
    # the robots now
    step: jax.Array  # () int32
    pos: jax.Array  # (N, 2)
    heading: jax.Array  # (N,)
    vel: jax.Array  # (N, 2) world frame
    omega: jax.Array  # (N,)
    goal_dist: jax.Array  # (N,)
    # communities now
    labels: jax.Array  # (N,) current community of each robot
    priority: jax.Array  # (S,) each community's priority (minus its mean goal distance)
    place: jax.Array  # (N, 2) each robot's formation place (community centroid + its offset)
    community_vel: jax.Array  # (N, 2) its community's mean velocity
    exchange: network.Exchange  # what each community has heard of the others
    # all_pairs: (N, N) bool pairs in conflict / whose discs overlap at this step (for onsets);
    # grid: (N,) bool robots in any such pair (onsets recompute the last step's pairs from pos)
    conflict: jax.Array
    collide: jax.Array
    yield_timer: jax.Array  # (N,) int32 steps left of a keep-right manoeuvre
    waited: jax.Array  # (N,) int32 steps the robot has waited in a row for a robot with priority
    held: jax.Array  # (N,) bool: the safety filter changed the robot's command at the last step
    surfaces: Surfaces | None  # the walls and obstacles seen from pos (None without the filter)
    # the episode so far
    path_length: jax.Array  # (N,)
    arrived: jax.Array  # (N,) bool
    arrival_step: jax.Array  # (N,) int32, -1 until arrival
    time_up: jax.Array  # () bool: the episode ended on the time limit
    # what the learners read
    potential: jax.Array  # (N,) formation potential Phi of the robots now (for the shaping term)
    robot_reward: jax.Array  # (N,) r_ind + lambda r_com of the last step
    state_index: jax.Array  # (N,) int32 tabular state
    rng: jax.Array


@struct.dataclass
class PairEvents:
    """The step's robot pairs in contact and in conflict, and which began this step: (N, N) over
    all pairs, or (N, K) on the short-range grid's slots (`pairs`, with `same` their community
    test)."""

    collide: jax.Array
    conflict: jax.Array
    collide_onset: jax.Array
    conflict_onset: jax.Array
    pairs: neighbors.Candidates | None
    same: jax.Array  # bool: the pair's robots are of one community
    counts: dict | None = None  # PAIR_COUNTS -> (N,) int32, from `pair_counts`
    nearest: jax.Array | None = None  # (N,) each robot's distance to its nearest robot (inf: none seen)

    def pair_counts(self) -> "PairEvents":
        """Per robot: its pairs of each kind (collide, ...) and, for the pair totals, those it
        counts (upper_*: each unordered pair once). On the grid all in a few packed reductions."""
        if self.pairs is None:
            later = jnp.triu(jnp.ones(self.collide.shape, bool), 1)
            count = lambda *m: jnp.stack([jnp.sum(x, axis=1, dtype=jnp.int32) for x in m], -1)
        else:
            later, count = self.pairs.later, neighbors.slot_counts
        on, same = self.collide_onset, self.same
        c = count(self.collide, on, self.conflict, self.conflict_onset, self.collide & later,
                  self.collide & same & later, on & later, on & same & later, self.conflict & later,
                  self.conflict_onset & later)
        return self.replace(counts=dict(zip(PAIR_COUNTS, c.T)))


PAIR_COUNTS = ("collide", "collide_onset", "conflict", "conflict_onset", "upper_collide", "upper_collide_within",
               "upper_onset", "upper_onset_within", "upper_conflict", "upper_conflict_onset")


@struct.dataclass
class Commands:
    """What the commands stage decides: the (v, omega) each robot drives, (N, ...), and what the
    safety filter keeps for the next step and reports."""

    cmd: jax.Array  # (N, 2)
    yield_timer: jax.Array  # (N,) int32 steps left of a keep-right manoeuvre
    waited: jax.Array  # (N,) int32 steps waited in a row
    held: jax.Array  # (N,) bool: the filter changed the command
    filter_cut: jax.Array  # (N,) the speed the filter took away, a fraction of max_speed
    waiting: jax.Array  # (N,) bool: waits for a robot with priority
    nonfinite: jax.Array  # (N,) bool: a non-finite command, replaced by stop


@struct.dataclass
class Nearest:
    """Each robot's nearest other robot (N, ...)."""

    vec: jax.Array  # (N, 2) p_j - p_i (0: none seen)
    dist: jax.Array  # (N,) inf: none seen
    same: jax.Array  # (N,) bool: of the robot's community
    vel: jax.Array  # (N, 2)


@struct.dataclass
class Sensed:
    """The percepts stage's result, per robot."""

    obs: jax.Array  # (N, D) Formula 1's observation
    state_index: jax.Array  # (N,) int32 tabular state
    place: jax.Array  # (N, 2) formation place
    wall_gap: jax.Array  # (N,) surface gap to the nearest wall
    obstacle_gap: jax.Array  # (N,) to the nearest obstacle (inf: none)
    robot_gap: jax.Array  # (N,) to the nearest robot
    nearest_dist: jax.Array  # (N,) centre distance to the nearest robot
    surfaces: Surfaces | None  # for the next step's filter (None without the filter)


@struct.dataclass
class Events:
    """Per robot (N,): what happened to it at this step, as the reward and the metrics read it."""

    overlapping: jax.Array  # bool: its disc overlaps another's
    collision_onset: jax.Array  # bool: an overlap began
    in_conflict: jax.Array  # bool: a robot of another community within the safety distance
    conflict_onset: jax.Array  # bool: such a conflict began
    touching_obstacle: jax.Array  # bool
    touching_wall: jax.Array  # bool
    near_gap: jax.Array  # surface gap to the nearest robot
    centroid_dist: jax.Array  # distance from its community's centroid


@struct.dataclass
class Kinematics:
    pos: jax.Array
    heading: jax.Array
    vel: jax.Array
    omega: jax.Array
    goal_dist: jax.Array


@struct.dataclass
class Communities:
    """The communication graph and what each community looks like (S, ...). The graph is over
    all pairs (N, N), or on the communication-range grid's candidate slots (N, M)."""

    dist: jax.Array  # (N, N) or (N, M)
    adj: jax.Array  # (N, N) or (N, M) bool
    pairs: neighbors.Candidates | None  # grid: the slots of dist and adj
    nbr_labels: jax.Array | None  # grid: (N, M) the community of each slot's robot
    labels: jax.Array  # (N,)
    counts: jax.Array  # (S,)
    centroid: jax.Array  # (S, 2)
    mean_vel: jax.Array  # (S, 2)
    mean_goal_dist: jax.Array  # (S,)
    radius: jax.Array  # (S,) largest member distance from the centroid
    spread: jax.Array  # (N,) each robot's distance from its centroid
    offsets: jax.Array  # (N, 2) each robot's formation offset d_i*


@struct.dataclass
class Observed:
    """The shared observe path's result (reset and step): the world updated to the new positions,
    and what the reward and the metrics read."""

    world: World
    obs: jax.Array
    communities: Communities
    exchange_now: jax.Array  # () bool: communities swapped aggregates at this step
    events: Events
    pairs: PairEvents


@struct.dataclass
class Outcome:
    """What a step's own metrics read (`STEP_METRICS`)."""

    commands: Commands
    events: Events
    arrived_now: jax.Array  # (N,) bool
    arrived: jax.Array  # (N,) bool
    terms: dict  # reward.TERMS -> (N,)


def _count(x: jax.Array) -> jax.Array:
    return jnp.sum(x).astype(jnp.float32)


# The metrics a step adds to the pair and graph metrics (which reset reports too), each key once
# beside its value: step reports these, reset reports them as zeros.
STEP_METRICS = {
    "env/obstacle_contacts": lambda o: _count(o.events.touching_obstacle),
    "env/wall_contacts": lambda o: _count(o.events.touching_wall),
    "env/arrivals": lambda o: _count(o.arrived_now),
    "env/arrived_fraction": lambda o: jnp.mean(o.arrived.astype(jnp.float32)),
    "env/nonfinite_commands": lambda o: _count(o.commands.nonfinite),
    **{f"reward/{k}": (lambda o, k=k: jnp.mean(o.terms[k])) for k in reward.TERMS},
}
FILTER_METRICS = {  # with the safety filter on
    "env/filter_interventions": lambda o: _count(o.commands.held),
    "env/filter_speed_cut": lambda o: jnp.sum(o.commands.filter_cut),
    "env/filter_waiting": lambda o: _count(o.commands.waiting),
}


class Ranges(NamedTuple):
    """The ranges the short-range and the communication-range pair queries serve, and their
    grids (None for all_pairs)."""

    near: float
    far: float
    near_grid: neighbors.Grid | None
    far_grid: neighbors.Grid | None


def env_from_run(run: RunConfig, scenario: ScenarioConfig | None = None, community: CommunityConfig | None = None,
                 control: ControlConfig | None = None) -> "CommqNavEnv":
    """The env of a run, or with other parts the env it is evaluated or benchmarked on: the run's
    discretizer and its learner's state and discount, so a changed gamma reaches every env."""
    return CommqNavEnv(scenario or run.scenario, community or run.community, control or run.control,
                       run.discretizer, state=run.learner.state, discount=run.learner.gamma)


class CommqNavEnv(Env):
    """Community-aware multi-robot navigation (`commq_nav` in Brax's registry).

    Build with config parts, or with flat keywords naming their fields (`scenario` may be a
    scenario name): `CommqNavEnv(num_robots=40, num_communities=5, lam=0.5, scenario="dense")`.
    `state` is what the robots' learners see: 'community' (s_i = [x_i, x̄_c(i)]) or
    'independent' (x_i only); `community_reward` (default: with the community state) adds
    lambda r_com to the reward. `discount` is the learner's gamma, for the formation shaping; None
    takes the run config's default (`LearnerConfig.gamma`): an env of a run comes from
    `env_from_run`, which passes the run's own.
    """

    def __init__(self, scenario: ScenarioConfig | str | None = None, community: CommunityConfig | None = None,
                 control: ControlConfig | None = None, discretizer: DiscretizerConfig | None = None,
                 state: str = "community", discount: float | None = None, **overrides):
        if isinstance(scenario, str):
            overrides["name"] = scenario
            scenario = None
        parts = split_overrides({"scenario": scenario, "community": community, "control": control,
                                 "discretizer": discretizer}, **overrides)
        for p in parts.values():
            p.check()
        if state not in STATES:
            raise ValueError(f"state={state!r} is invalid: allowed one of {STATES}")
        self.scenario, self.community = parts["scenario"], parts["community"]
        self.control, self.discretizer = parts["control"], parts["discretizer"]
        check_control_against(self.control, self.scenario)
        self.state_kind = state
        self.discount = float(LearnerConfig().gamma if discount is None else discount)
        self.community_state = state == "community"
        self.lam = float(self.community.lam) if self.community.adds_community_reward(state) else 0.0

        cfg = self.scenario
        n = cfg.num_robots
        self.num_robots = n
        self.num_labels = cfg.num_communities if self.community.label_source == "assigned" else n
        lay = layout.scenario_layout(cfg)
        self.episode_steps = layout.episode_limit(cfg)  # the time limit in decisions
        cells = layout.placement_cells(cfg, lay)
        width = max(len(c) for c in cells)
        self._cells = jnp.asarray(np.stack([np.pad(c, ((0, width - len(c)), (0, 0))) for c in cells]), jnp.float32)
        self._cell_count = jnp.asarray([len(c) for c in cells])
        self._task_labels = jnp.asarray(cfg.assigned_labels)
        self._goals = jnp.asarray(layout.goal_places(cfg, lay), jnp.float32)
        # members[k] = robot indices of task community k (padded with -1), for per-community assignment
        sizes = cfg.community_sizes
        members = -np.ones((cfg.num_communities, max(sizes)), np.int32)
        for k, start in enumerate(np.cumsum((0,) + sizes[:-1])):
            members[k, :sizes[k]] = np.arange(start, start + sizes[k])
        self._members = jnp.asarray(members)
        self._travel_heading = jnp.asarray(lay.travel_heading, jnp.float32)
        self._grid = cfg.neighbors == "grid"
        self._near_range, self._far_range, self._near_grid, self._far_grid = self._ranges()

        self._per_robot = cfg.mjx_layout == "per_robot"
        self.mj_model: mujoco.MjModel = scene.build_model(cfg, 1 if self._per_robot else n)
        # On this process's own device: MJX otherwise takes jax.devices()[0], which in a
        # multi-process run belongs to process 0 only.
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(self.mj_model, device=device, impl="jax")
        data0 = mjx.make_data(self.mj_model, device=device, impl="jax")
        if self._per_robot:
            data0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), data0)
        self.mjx_data0 = data0  # public: the blank data a reset fills (benchmarks step it bare)

    def _ranges(self) -> Ranges:
        """Each grid cell is at least as wide as the longest range its pairs are read at, so no
        pair in range is missed while no cell overflows."""
        cfg, ctl = self.scenario, self.control
        r = cfg.robot_radius
        near = [2 * r, cfg.safety_distance]
        if ctl.safety_filter:  # pairs beyond the filter's reach can never bind it
            near.append(control.filter_reach(dt=cfg.decision_dt, robot_radius=r, margin=ctl.safety_margin,
                                             barrier_rate=ctl.barrier_rate, yield_share=ctl.yield_share,
                                             max_speed=cfg.max_speed, sensing_range=ctl.sensing_range))
            if ctl.steer_gain > 0:
                near.append(ctl.steer_range + 2 * r)
        if ctl.formation_blend > 0 and ctl.formation_repulsion > 0:
            near.append(ctl.repulsion_range + 2 * r)
        far = max(cfg.comm_range, *near)
        if not self._grid:
            return Ranges(max(near), far, None, None)
        return Ranges(max(near), far, neighbors.Grid.covering(cfg.arena, max(near), cfg.grid_near_capacity),
                      neighbors.Grid.covering(cfg.arena, far, cfg.grid_cell_capacity))

    # ------------------------------------------------------------------ Brax Env interface
    @property
    def observation_size(self) -> int:
        return features.observation_size(self.community_state)

    @property
    def action_size(self) -> int:
        """Length of one world's action vector: one discrete decision per robot."""
        return self.num_robots

    @property
    def num_actions(self) -> int:
        return control.NUM_ACTIONS

    @property
    def num_states(self) -> int:
        return features.num_states(self.discretizer, self.community_state, self.control.safety_filter)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.scenario.decision_dt

    def describe(self) -> str:
        """One line: the state the learners see."""
        sizes = " x ".join(map(str, features.digit_sizes(self.discretizer, self.community_state,
                                                          self.control.safety_filter)))
        return (f"{self.state_kind} state: {self.num_states} tabular states ({sizes}) or "
                f"{self.observation_size} features; {self.num_actions} actions; lambda {self.lam:g}")

    @staticmethod
    def world(state: State) -> World:
        return state.info["world"]

    # ------------------------------------------------------------------ stage: commands
    def _commands(self, w: World, action: jax.Array) -> Commands:
        """Action -> (v, omega) -> formation blend -> parking -> wall guard -> safety filter.
        A command with a non-finite entry is replaced by stop (0, 0) and counted."""
        cfg, ctl = self.scenario, self.control
        finite = jnp.all(jnp.isfinite(action), axis=-1) if action.ndim == 2 else jnp.ones(action.shape, bool)
        if action.ndim == 1 and ctl.action_frame == "goal":
            cmd = control.goal_frame_command(action, w.pos, w.heading, w.goal, cfg.max_speed, cfg.max_turn_rate)
        else:
            cmd = control.to_command(jnp.where(finite[:, None], action, 0.0) if action.ndim == 2 else action,
                                     cfg.max_speed, cfg.max_turn_rate)
        pairs = neighbors.candidates(w.pos, self._near_grid, ((w.labels, -1),)) if self._grid else None
        labels_j = pairs.extra[0] if self._grid else None
        if ctl.formation_blend > 0:
            form = control.formation_command(w.pos, w.heading, w.place, w.community_vel, ctl.formation_gain,
                                             ctl.projection_distance, cfg.max_speed, cfg.max_turn_rate, w.labels,
                                             ctl.formation_repulsion, ctl.repulsion_range, cfg.robot_radius, pairs,
                                             labels_j)
            cmd = control.blend(cmd, form, ctl.formation_blend)
        active = ~w.arrived
        cmd = jnp.where(active[:, None], cmd, 0.0)  # an arrived robot parks
        r = cfg.robot_radius
        cmd = control.wall_guard(w.pos, w.heading, cmd, cfg.decision_dt, r, cfg.arena - r)
        none = jnp.zeros_like(active)
        out = Commands(cmd=cmd, yield_timer=w.yield_timer, waited=w.waited, held=none,
                       filter_cut=jnp.zeros(active.shape), waiting=none, nonfinite=~finite)
        return self._filter(w, out, active, pairs, labels_j) if ctl.safety_filter else out

    def _filter(self, w: World, c: Commands, active: jax.Array, pairs: neighbors.Candidates | None,
                labels_j: jax.Array | None) -> Commands:
        """Avoidance steering and the safety filter (`control.safety_filter`) on the commands;
        the robots' yield-manoeuvre timers and wait counts for the next step, which robots the
        filter held back (changed their command) and the speed it took away."""
        cfg, ctl = self.scenario, self.control
        r, cmd = cfg.robot_radius, c.cmd
        if ctl.steer_gain > 0:
            cmd = control.avoid_steering(cmd, w.pos, w.heading, r, ctl.steer_range, ctl.steer_gain, cfg.max_turn_rate,
                                         pairs=pairs)
        shares = control.pair_shares(w.labels, w.priority, w.exchange.priority, w.exchange.valid, ctl.yield_share,
                                     pairs, labels_j)
        f = control.safety_filter(
            cmd, w.pos, w.heading, shares, w.surfaces.normal, w.surfaces.gap, (w.yield_timer > 0) & active, w.waited,
            dt=cfg.decision_dt, robot_radius=r, margin=ctl.safety_margin, barrier_rate=ctl.barrier_rate,
            sensing_range=ctl.sensing_range, yield_turn=ctl.yield_turn, max_speed=cfg.max_speed,
            max_turn_rate=cfg.max_turn_rate, max_wait=ctl.max_wait, pairs=pairs)
        cut = jnp.maximum(cmd[:, 0] - f.cmd[:, 0], 0.0) / cfg.max_speed
        timer = jnp.where(f.started, ctl.yield_steps, jnp.maximum(w.yield_timer - 1, 0))
        return c.replace(cmd=f.cmd, yield_timer=timer, waited=jnp.where(f.waiting, w.waited + 1, 0), waiting=f.waiting,
                         filter_cut=cut,
                         held=active & ((cut > 1e-3) | (jnp.abs(cmd[:, 1] - f.cmd[:, 1]) > 1e-3)))

    # ------------------------------------------------------------------ stage: physics
    def _physics(self, data: mjx.Data, cmd: jax.Array) -> mjx.Data:
        """MJX substeps; each re-aims the velocity target along the robot's chord heading."""
        dt = self.scenario.decision_dt / self.scenario.substeps
        step = jax.vmap(mjx.step, in_axes=(None, 0)) if self._per_robot else mjx.step
        v, w = cmd[:, 0], cmd[:, 1]
        vc = control.chord_speed(v, w, dt)
        n = self.num_robots

        def substep(data, _):
            qpos, qvel = data.qpos.reshape(n, 3), data.qvel.reshape(n, 3)
            th = control.chord_heading(qpos[:, 2], w, dt)
            target = jnp.stack([vc * jnp.cos(th), vc * jnp.sin(th), w], -1)
            ctrl = target + (target - qvel) / scene.TRACKING_STIFFNESS
            data = data.replace(ctrl=ctrl.reshape(data.ctrl.shape))
            return step(self.mjx_model, data), None

        data, _ = jax.lax.scan(substep, data, None, length=self.scenario.substeps)
        return data

    # ------------------------------------------------------------------ stage: kinematics
    def _kinematics(self, data: mjx.Data, goal: jax.Array) -> Kinematics:
        n = self.num_robots
        qpos, qvel = data.qpos.reshape(n, 3), data.qvel.reshape(n, 3)
        pos = qpos[:, :2]
        return Kinematics(pos=pos, heading=_wrap(qpos[:, 2]), vel=qvel[:, :2], omega=qvel[:, 2],
                          goal_dist=jnp.linalg.norm(goal - pos, axis=-1))

    # ------------------------------------------------------------------ stage: graph and communities
    def _labels(self, w: World, adj: jax.Array, pairs, key: jax.Array, cold: bool) -> jax.Array:
        if self.community.label_source == "assigned":
            return w.task_labels
        sweeps = self.community.detect_iters * (3 if cold else 1)
        if pairs is None:
            detect = lambda prev: network.detect_communities(adj, prev, key, sweeps)
        else:
            detect = lambda prev: network.detect_communities_list(pairs.idx, adj, prev, key, sweeps)
        if cold:
            return detect(jnp.arange(self.num_robots, dtype=jnp.int32))
        due = jnp.mod(w.step, self.community.detect_every) == 0
        return jax.lax.cond(due, lambda: detect(w.labels), lambda: w.labels)

    def _community_heading(self, labels, kin: Kinematics, goal) -> jax.Array:
        """(S,) direction each community travels: the task's, or its members' mean goal direction."""
        if self.community.label_source == "assigned":
            return self._travel_heading
        to_goal = goal - kin.pos
        unit = to_goal / jnp.maximum(jnp.linalg.norm(to_goal, axis=-1, keepdims=True), 1e-6)
        mean, _ = network.segment_mean(unit, labels, self.num_labels)
        return jnp.arctan2(mean[:, 1], mean[:, 0])

    def _communities(self, w: World, kin: Kinematics, key: jax.Array, cold: bool) -> Communities:
        cfg, s = self.scenario, self.num_labels
        k_drop, k_detect = jax.random.split(key)
        drop = self.community.link_drop_prob
        assigned = self.community.label_source == "assigned"
        if self._grid:  # assigned labels are known now: gathered with the positions
            pairs = neighbors.candidates(kin.pos, self._far_grid, ((w.task_labels, -1),) if assigned else ())
            dist = pairs.dist
            adj = network.comm_graph_list(pairs, cfg.comm_range, k_drop, drop)
        else:
            pairs, dist = None, network.pairwise_distance(kin.pos)
            adj = network.comm_graph(dist, cfg.comm_range, k_drop, drop)
        labels = self._labels(w, adj, pairs, k_detect, cold)
        centroid, counts = network.segment_mean(kin.pos, labels, s)
        mean_vel, _ = network.segment_mean(kin.vel, labels, s)
        mean_gd, _ = network.segment_mean(kin.goal_dist, labels, s)
        spread = jnp.linalg.norm(kin.pos - centroid[labels], axis=-1)
        radius = jnp.where(counts > 0, jax.ops.segment_max(spread, labels, s), 0.0)
        rank = w.rank if self.community.label_source == "assigned" else features.rank_in_community(labels)
        offsets = features.desired_offsets(labels, rank, self._community_heading(labels, kin, w.goal),
                                           cfg.formation_shape, cfg.formation_spacing, s)
        nbr_labels = None if pairs is None else pairs.extra[0] if assigned else neighbors.take(pairs, labels, -1)
        return Communities(dist=dist, adj=adj, pairs=pairs, nbr_labels=nbr_labels, labels=labels, counts=counts,
                           centroid=centroid, mean_vel=mean_vel, mean_goal_dist=mean_gd, radius=radius, spread=spread,
                           offsets=offsets)

    # ------------------------------------------------------------------ stage: exchange
    def _exchange(self, w: World, c: Communities, now: jax.Array) -> network.Exchange:
        if c.pairs is None:
            links = network.community_links(c.adj, c.labels, self.num_labels)
        else:
            links = network.community_links_list(c.adj, c.labels, c.nbr_labels, self.num_labels)
        return network.exchange(w.exchange, links, c.centroid, c.mean_vel, c.radius, -c.mean_goal_dist,
                                c.counts, now, self.control.exchange)

    # ------------------------------------------------------------------ stage: percepts and features
    def _percepts(self, kin: Kinematics, goal: jax.Array, c: Communities, rx: network.Exchange, held: jax.Array,
                  near: neighbors.Candidates | None) -> Sensed:
        """Each robot's percepts, its observation (Formula 1) and its tabular state index; also
        the surface gaps and each robot's distance to its nearest robot."""
        cfg, s = self.scenario, self.num_labels
        own = c.labels
        rc, rv = rx.centroid[own], rx.vel[own]  # (N, S, 2): what my community knows of each other one
        valid = rx.valid[own] & (jnp.arange(s)[None, :] != own[:, None])
        dc = jnp.where(valid, jnp.linalg.norm(rc - kin.pos[:, None], axis=-1), jnp.inf)
        j = jnp.argmin(dc, axis=-1)
        pick = lambda a: jnp.take_along_axis(a, j.reshape((-1, 1) + (1,) * (a.ndim - 2)), 1)[:, 0]
        other_known = jnp.any(valid, axis=-1)

        vecs, dists = geometry.surfaces(kin.pos, cfg.obstacle_set, cfg.arena, jnp)
        nearest = jnp.argmin(dists, axis=-1)
        obst_vec = jnp.take_along_axis(vecs, nearest[:, None, None], 1)[:, 0]
        nr = self._nearest_robot(kin, c, near)
        closing = -jnp.sum(nr.vec * (nr.vel - kin.vel), -1) / jnp.maximum(jnp.linalg.norm(nr.vec, axis=-1), 1e-6)
        ego = lambda v: features.rotate(v, -kin.heading)
        place = c.centroid[own] + c.offsets
        p = features.Percepts(
            goal_ego=ego(goal - kin.pos),
            speed=jnp.linalg.norm(kin.vel, axis=-1),
            turn_rate=kin.omega,
            obstacle_ego=ego(obst_vec),
            obstacle_gap=jnp.min(dists, -1) - cfg.robot_radius,
            robot_ego=ego(nr.vec),
            robot_gap=nr.dist - 2 * cfg.robot_radius,
            robot_closing=closing,
            robot_same=nr.same,
            held=held,
            centroid_ego=ego(c.centroid[own] - kin.pos),
            community_vel_ego=ego(c.mean_vel[own]),
            community_progress=c.mean_goal_dist[own] - kin.goal_dist,
            place_ego=ego(place - kin.pos),
            other_known=other_known,
            other_ego=jnp.where(other_known[:, None], ego(pick(rc) - kin.pos), 0.0),
            other_radius=jnp.where(other_known, pick(rx.radius[own]), 0.0),
            other_vel_ego=jnp.where(other_known[:, None], ego(pick(rv) - kin.vel), 0.0),
        )
        obs = features.observation(p, cfg.arena, cfg.max_speed, cfg.max_turn_rate, self.community_state)
        state_index = features.discretize(p, self.discretizer, self.community_state, self.control.safety_filter)
        # surface gaps: walls first (geometry.NUM_WALLS), then obstacles
        wall_gap = jnp.min(dists[:, :geometry.NUM_WALLS], -1) - cfg.robot_radius
        obstacle_gap = (jnp.min(dists[:, geometry.NUM_WALLS:], -1) - cfg.robot_radius
                        if dists.shape[1] > geometry.NUM_WALLS else jnp.full_like(wall_gap, jnp.inf))
        return Sensed(obs=obs, state_index=state_index, place=place, wall_gap=wall_gap, obstacle_gap=obstacle_gap,
                      robot_gap=p.robot_gap, nearest_dist=nr.dist,
                      surfaces=self._filter_surfaces(vecs, dists) if self.control.safety_filter else None)

    def _filter_surfaces(self, vecs: jax.Array, dists: jax.Array) -> Surfaces:
        """`geometry.surfaces`' vectors and distances as the safety filter reads them."""
        normal = -vecs / jnp.maximum(jnp.linalg.norm(vecs, axis=-1, keepdims=True), 1e-9)
        return Surfaces(normal=normal, gap=dists - self.scenario.robot_radius)

    def _nearest_robot(self, kin: Kinematics, c: Communities, near: neighbors.Candidates | None) -> Nearest:
        """Per robot the vector to its nearest other robot, their distance, whether it is of the
        robot's community and its velocity. On the grid the nearer of the short-range list's and
        the communication-range list's nearest, so that a full far cell (a jam) cannot hide a
        close robot; a robot with none within the communication range sees none (vector 0,
        distance inf)."""
        if c.pairs is None:
            rdist = jnp.where(jnp.eye(self.num_robots, dtype=bool), jnp.inf, c.dist)
            at = jnp.argmin(rdist, axis=-1)
            return Nearest(vec=kin.pos[at] - kin.pos, dist=jnp.min(rdist, axis=-1), same=c.labels[at] == c.labels,
                           vel=kin.vel[at])

        def nearest(p: neighbors.Candidates, within: float):
            dist, slot = neighbors.argmin_last(p.dist)  # padding and i itself sit FAR away
            at = lambda a: jnp.take_along_axis(a, slot[:, None], 1)[:, 0]
            vec = -jnp.stack([at(p.dx), at(p.dy)], -1)  # p_j - p_i
            return jnp.where(dist < within, dist, jnp.inf), p.robot(at(p.src)), vec

        (dn, jn, vn), (df, jf, vf) = nearest(near, self._near_range), nearest(c.pairs, self._far_range)
        by_near = dn <= df
        dist = jnp.where(by_near, dn, df)
        found = jnp.isfinite(dist)
        j = jnp.where(found, jnp.where(by_near, jn, jf), 0)
        to_near = jnp.where(found[:, None], jnp.where(by_near[:, None], vn, vf), 0.0)
        return Nearest(vec=to_near, dist=dist, same=found & (c.labels[j] == c.labels),
                       vel=jnp.where(found[:, None], kin.vel[j], kin.vel))

    def _near_pairs(self, prev: World, kin: Kinematics, labels: jax.Array) -> neighbors.Candidates:
        """The short-range grid's candidates now, with each slot's community and its robot's
        position and community at the last step (for the onsets), in one gather."""
        far = neighbors.FAR
        return neighbors.candidates(kin.pos, self._near_grid, ((labels, -1), (prev.pos[:, 0], far),
                                                               (prev.pos[:, 1], far), (prev.labels, -1)))

    def _pair_events(self, prev: World, labels: jax.Array, c: Communities, p: neighbors.Candidates | None,
                     cold: bool) -> PairEvents:
        """Contacts and conflicts now, and their onsets against the last step's (none at reset).
        On the grid the last step's pairs are recomputed from its positions and communities
        (`prev`), so no (N, N) state is kept: the same pairs the all-pairs path stores."""
        cfg = self.scenario
        r2, safe = 2 * cfg.robot_radius, cfg.safety_distance
        if not self._grid:
            collide = metrics.collision_matrix(c.dist, cfg.robot_radius)
            conflict = metrics.conflict_matrix(c.dist, labels, safe)
            was_collide, was_conflict, p = prev.collide, prev.conflict, None
            same = labels[:, None] == labels[None, :]
        else:
            lab_j, px_j, py_j, plab_j = p.extra
            same = lab_j == labels[:, None]
            collide = p.valid & (p.dist < r2)
            conflict = p.valid & (p.dist < safe) & ~same
            pdx, pdy = prev.pos[:, 0, None] - px_j, prev.pos[:, 1, None] - py_j
            pd = jnp.sqrt(pdx * pdx + pdy * pdy + 1e-12)
            was_collide = pd < r2
            was_conflict = (pd < safe) & (plab_j != prev.labels[:, None])
        if cold:
            was_collide, was_conflict = collide, conflict
        return PairEvents(collide=collide, conflict=conflict, collide_onset=collide & ~was_collide,
                          conflict_onset=conflict & ~was_conflict, pairs=p, same=same)

    # ------------------------------------------------------------------ the shared observe path
    def _observe(self, w: World, kin: Kinematics, key: jax.Array, cold: bool) -> Observed:
        """Graph and communities -> exchange -> percepts, and the step's pairwise events."""
        c = self._communities(w, kin, key, cold)
        exchange_now = jnp.asarray(cold) | (jnp.mod(w.step, self.community.exchange_every) == 0)
        rx = self._exchange(w, c, exchange_now)
        near = self._near_pairs(w, kin, c.labels) if self._grid else None
        sensed = self._percepts(kin, w.goal, c, rx, w.held, near)
        pe = self._pair_events(w, c.labels, c, near, cold).pair_counts().replace(nearest=sensed.nearest_dist)
        n_of = pe.counts
        formation_dev = jnp.linalg.norm((kin.pos - c.centroid[c.labels]) - c.offsets, axis=-1)
        grid = self._grid
        w = w.replace(pos=kin.pos, heading=kin.heading, vel=kin.vel, omega=kin.omega, goal_dist=kin.goal_dist,
                      labels=c.labels, priority=-c.mean_goal_dist, place=sensed.place,
                      community_vel=c.mean_vel[c.labels], exchange=rx,
                      conflict=n_of["conflict"] > 0 if grid else pe.conflict,
                      collide=n_of["collide"] > 0 if grid else pe.collide, state_index=sensed.state_index,
                      potential=reward.formation_potential(self.community, formation_dev), surfaces=sensed.surfaces)
        events = Events(overlapping=n_of["collide"] > 0, collision_onset=n_of["collide_onset"] > 0,
                        touching_obstacle=sensed.obstacle_gap < CONTACT_TOL,
                        touching_wall=sensed.wall_gap < CONTACT_TOL, near_gap=sensed.robot_gap, centroid_dist=c.spread, in_conflict=n_of["conflict"] > 0,
                        conflict_onset=n_of["conflict_onset"] > 0)
        return Observed(world=w, obs=sensed.obs, communities=c, exchange_now=exchange_now, events=events, pairs=pe)

    def _graph_metrics(self, c: Communities, pe: PairEvents, exchange_now) -> dict:
        s = self.num_labels
        if c.pairs is None:
            msgs = network.message_counts(c.adj, c.labels, s, exchange_now)
            _, bridge_robots = network.bridges(c.adj, c.labels)
            q = network.modularity(c.adj, c.labels, s)
            min_sep = metrics.min_separation(c.dist)
        else:
            msgs = network.message_counts_list(c.adj, c.labels, c.nbr_labels, s, exchange_now)
            _, bridge_robots = network.bridges_list(c.adj, c.labels, c.nbr_labels)
            q = network.modularity_list(c.adj, c.labels, c.nbr_labels, s)
            min_sep = jnp.min(pe.nearest)  # the nearest-robot distances: within range, from both lists
        return {
            "env/min_separation": min_sep,
            "env/modularity": q,
            "env/num_communities": jnp.sum(c.counts > 0).astype(jnp.float32),
            "env/bridge_robots": jnp.sum(bridge_robots).astype(jnp.float32),
            "env/messages_community": msgs["community"],
            "env/messages_all_neighbours": msgs["all_neighbours"],
            "env/messages_all_to_all": msgs["all_to_all"],
        }

    def _pair_metrics(self, w: World, c: Communities, pe: PairEvents, exchange_now) -> dict:
        s = self.num_labels
        no_grid = pe.pairs is None
        near_over = jnp.zeros(()) if no_grid else pe.pairs.overflow.astype(jnp.float32)
        overflow = near_over if no_grid else near_over + c.pairs.overflow.astype(jnp.float32)
        up = lambda k: jnp.sum(pe.counts[f"upper_{k}"]).astype(jnp.float32)  # exact: integer counts
        return {
            "env/collisions": up("collide"),
            "env/collisions_within": up("collide_within"),
            "env/collisions_between": up("collide") - up("collide_within"),
            "env/collision_onsets": up("onset"),
            "env/collision_onsets_within": up("onset_within"),
            "env/collision_onsets_between": up("onset") - up("onset_within"),
            "env/conflicts": up("conflict"),
            "env/conflict_onsets": up("conflict_onset"),
            "env/formation_error": metrics.formation_error(w.pos, c.labels, c.offsets, s),
            "env/mean_goal_distance": jnp.mean(w.goal_dist),
            "env/grid_overflow": overflow,
            "env/grid_overflow_near": near_over,
            **self._graph_metrics(c, pe, exchange_now),
        }

    # ------------------------------------------------------------------ reset
    def reset(self, rng: jax.Array) -> State:
        """Robots placed without overlap inside their community's region, random headings."""
        cfg = self.scenario
        k_place, k_jit, k_head, k_rest = jax.random.split(rng, 4)
        starts = []
        width = self._cells.shape[1]
        for c, size in enumerate(cfg.community_sizes):
            score = jnp.where(jnp.arange(width) < self._cell_count[c],
                              jax.random.uniform(jax.random.fold_in(k_place, c), (width,)), jnp.inf)
            starts.append(self._cells[c][jnp.argsort(score)[:size]])
        pos = jnp.concatenate(starts, 0)
        jit = layout.PLACEMENT_JITTER
        pos = pos + jax.random.uniform(k_jit, pos.shape, minval=-jit, maxval=jit)
        heading = jax.random.uniform(k_head, (self.num_robots,), minval=-jnp.pi, maxval=jnp.pi)
        if cfg.goal_assignment == "index":
            return self.reset_to(k_rest, pos, heading)
        goal, rank = self.assign_goals(pos)
        return self.reset_to(k_rest, pos, heading, goal=goal, rank=rank)

    def assign_goals(self, pos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Each robot's goal place (N, 2) and formation rank (N,): within each task community,
        the assignment of its goal places with the least total squared travel (so the community
        keeps its arrangement: the robots in front take the places in front), never more total
        travel than index order."""
        m = self._members  # (K, n)
        real = m >= 0
        start = pos[jnp.maximum(m, 0)]  # (K, n, 2)
        places = self._goals[jnp.maximum(m, 0)]  # goal places by rank within the community
        both = real[:, :, None] & real[:, None, :]
        dist = jnp.where(both, jnp.linalg.norm(start[:, :, None] - places[:, None, :], axis=-1), jnp.inf)
        perm = assignment.assign(dist ** 2, guard=dist)  # (K, n): member p takes rank perm[p]
        idx = jnp.where(real, m, self.num_robots)  # padding scatters out of range (dropped)
        goal = jnp.zeros_like(self._goals).at[idx].set(jnp.take_along_axis(places, perm[..., None], 1), mode="drop")
        rank = jnp.zeros((self.num_robots,), jnp.int32).at[idx].set(perm.astype(jnp.int32), mode="drop")
        return goal, rank

    def reset_to(self, rng: jax.Array, pos: jax.Array, heading: jax.Array, goal: jax.Array | None = None,
                 task_labels: jax.Array | None = None, rank: jax.Array | None = None) -> State:
        """A state with the given poses (N, 2), (N,) and optionally goals (N, 2), task
        communities (N,) and formation ranks (N,) (tests, figures, hand-made scenarios)."""
        n, s = self.num_robots, self.num_labels
        task_labels = self._task_labels if task_labels is None else jnp.asarray(task_labels, jnp.int32)
        rank = features.rank_in_community(task_labels) if rank is None else jnp.asarray(rank, jnp.int32)
        goal = self._goals if goal is None else jnp.asarray(goal, jnp.float32)
        k_obs, k_next = jax.random.split(rng)
        qpos = jnp.concatenate([pos, heading[:, None]], -1)
        data = self.mjx_data0.replace(qpos=qpos.reshape(self.mjx_data0.qpos.shape))
        zeros, false = jnp.zeros((n,)), jnp.zeros((n,), bool)
        pair_shape = (n,) if self._grid else (n, n)
        w = World(
            goal=goal, task_labels=task_labels, rank=rank, start_pos=pos, step=jnp.zeros((), jnp.int32),
            pos=pos, heading=heading, vel=jnp.zeros((n, 2)), omega=zeros, goal_dist=zeros,
            labels=task_labels if self.community.label_source == "assigned" else jnp.arange(n, dtype=jnp.int32),
            priority=jnp.zeros((s,)), place=pos, community_vel=jnp.zeros((n, 2)),
            exchange=network.Exchange.empty(s), conflict=jnp.zeros(pair_shape, bool), collide=jnp.zeros(pair_shape, bool),
            yield_timer=jnp.zeros((n,), jnp.int32), waited=jnp.zeros((n,), jnp.int32), held=false, surfaces=None,
            path_length=zeros, arrived=false, arrival_step=jnp.full((n,), -1, jnp.int32), time_up=jnp.zeros((), bool),
            potential=zeros, robot_reward=zeros, state_index=jnp.zeros((n,), jnp.int32), rng=k_next)
        o = self._observe(w, self._kinematics(data, goal), k_obs, cold=True)
        m = {**self._pair_metrics(o.world, o.communities, o.pairs, o.exchange_now),
             **{k: jnp.zeros(()) for k in self._step_metrics()}}
        return State(pipeline_state=data, obs=o.obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=m,
                     info={"world": o.world})

    def _step_metrics(self) -> dict:
        """Key -> value from the step's `Outcome`, for the metrics a step adds."""
        return {**STEP_METRICS, **(FILTER_METRICS if self.control.safety_filter else {})}

    # ------------------------------------------------------------------ step
    def step(self, state: State, action: jax.Array) -> State:
        """One decision of every robot: `action` int (N,) indices into `control.action_table`
        (clipped into range) or float (N, 2) (v, omega) commands (clipped to the limits; a
        non-finite command is replaced by stop and counted in env/nonfinite_commands)."""
        action = self._checked(action)
        prev = self.world(state)
        cmds = self._commands(prev, action)
        data = self._physics(state.pipeline_state, cmds.cmd)
        key, k_obs = jax.random.split(prev.rng)
        w = prev.replace(step=prev.step + 1, yield_timer=cmds.yield_timer, waited=cmds.waited, held=cmds.held, rng=key)
        o = self._observe(w, self._kinematics(data, w.goal), k_obs, cold=False)
        w, ev = o.world, o.events
        active = ~prev.arrived
        arrived_now = active & (w.goal_dist < self.scenario.goal_radius)
        robot_reward, terms = reward.community_reward(
            self.community, self.lam, discount=self.discount, prev_goal_dist=prev.goal_dist, goal_dist=w.goal_dist,
            active=active, arrived_now=arrived_now, collision_onset=ev.collision_onset, overlapping=ev.overlapping,
            near_gap=ev.near_gap, touching=ev.touching_obstacle | ev.touching_wall, filter_cut=cmds.filter_cut,
            prev_potential=prev.potential, potential=w.potential, centroid_dist=ev.centroid_dist,
            conflict_onset=ev.conflict_onset, in_conflict=ev.in_conflict)
        # the episode ends when every robot has arrived or on the time limit (the task's; resets are
        # the loop's, `training.make_chunk`, which draws them once per chunk)
        arrived = prev.arrived | arrived_now
        all_arrived = jnp.all(arrived)
        time_up = w.step >= self.episode_steps
        w = w.replace(path_length=prev.path_length + jnp.linalg.norm(w.pos - prev.pos, axis=-1), arrived=arrived,
                      arrival_step=jnp.where(arrived_now, w.step, prev.arrival_step),
                      time_up=time_up & ~all_arrived, robot_reward=robot_reward)
        out = Outcome(commands=cmds, events=ev, arrived_now=arrived_now, arrived=arrived, terms=terms)
        m = {**self._pair_metrics(w, o.communities, o.pairs, o.exchange_now),
             **{k: f(out) for k, f in self._step_metrics().items()}}
        done = (all_arrived | time_up).astype(jnp.float32)
        return state.replace(pipeline_state=data, obs=o.obs, reward=jnp.mean(robot_reward), done=done, metrics=m,
                             info={**state.info, "world": w})

    def _checked(self, action) -> jax.Array:
        action = jnp.asarray(action)
        n = self.num_robots
        ok = action.shape == (n,) if jnp.issubdtype(action.dtype, jnp.integer) else action.shape == (n, 2)
        if not ok or action.dtype == jnp.bool_:
            raise ValueError(f"action of shape {action.shape} and dtype {action.dtype} is invalid: allowed int ({n},) "
                             f"action indices or float ({n}, 2) (v, omega) commands for one world")
        return action

    # ------------------------------------------------------------------ checkpoints
    @staticmethod
    def checkpoint_state(state: State) -> dict:
        """The part of a (batched) state a checkpoint keeps: mjx.Data cut to what a step reads,
        the world's fields but its surfaces (they follow from the positions; so checkpoints keep
        the tree they had before the world held them)."""
        data = {k: getattr(state.pipeline_state, k) for k in _DATA_KEEP}
        w = state.info["world"]
        world = {f.name: getattr(w, f.name) for f in dataclasses.fields(w) if f.name != "surfaces"}
        return {"data": data, "obs": state.obs, "reward": state.reward, "done": state.done,
                "metrics": state.metrics, "world": world}

    def restore_state(self, kept: dict, template: State) -> State:
        """Inverse of `checkpoint_state`, rebuilding mjx.Data from the template's and the
        surfaces from the positions."""
        data = template.pipeline_state.replace(**kept["data"])
        pos = kept["world"]["pos"]
        w = World(**kept["world"], surfaces=jax.jit(self._surfaces_at)(pos) if self.control.safety_filter else None)
        return template.replace(pipeline_state=data, obs=kept["obs"], reward=kept["reward"], done=kept["done"],
                                metrics=kept["metrics"], info={**template.info, "world": w})

    def _surfaces_at(self, pos: jax.Array) -> Surfaces:
        """`Surfaces` of positions (..., N, 2), any leading axes (one row of points at a time)."""
        cfg = self.scenario
        flat = pos.reshape(-1, 2)
        s = self._filter_surfaces(*geometry.surfaces(flat, cfg.obstacle_set, cfg.arena, jnp))
        return jax.tree.map(lambda x: x.reshape(pos.shape[:-1] + x.shape[1:]), s)


_brax_envs.register_environment(ENV_NAME, CommqNavEnv)
