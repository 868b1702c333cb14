"""The typed state of one world and what each stage hands the next; robots on the leading axis
(N, ...), community ids in [0, S) with S = num_labels. Pair arrays are on the slots of the
neighbour structure (`neighbors.Candidates`): (N, N) over all pairs, (N, K) on a grid."""

from __future__ import annotations

import jax
from flax import struct

from commq_mjx import communication, neighbors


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
    """Everything one world keeps between steps."""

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
    exchange: communication.Exchange  # what each community has heard of the others
    # pairs in conflict / whose discs overlap at this step, for the next step's onsets
    # (`events.kept`): all pairs (N, N) bool; grid (N,) bool robots in any such pair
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
class Commands:
    """What the drive stage decides: the (v, omega) each robot drives, (N, ...), and what the
    safety filter keeps for the next step and reports."""

    cmd: jax.Array  # (N, 2)
    yield_timer: jax.Array  # (N,) int32 steps left of a keep-right manoeuvre
    waited: jax.Array  # (N,) int32 steps waited in a row
    held: jax.Array  # (N,) bool: the filter changed the command
    filter_cut: jax.Array  # (N,) the speed the filter took away, a fraction of max_speed
    waiting: jax.Array  # (N,) bool: waits for a robot with priority
    nonfinite: jax.Array  # (N,) bool: a non-finite command, replaced by stop


@struct.dataclass
class Kinematics:
    """The robots as the physics left them."""

    pos: jax.Array  # (N, 2)
    heading: jax.Array  # (N,) in [-pi, pi)
    vel: jax.Array  # (N, 2)
    omega: jax.Array  # (N,)
    goal_dist: jax.Array  # (N,)


@struct.dataclass
class Communities:
    """The communication graph on the communication-range candidates and what each community
    looks like (S, ...)."""

    pairs: neighbors.Candidates  # (N, K) slots of adj
    adj: jax.Array  # (N, K) bool links
    nbr_labels: jax.Array  # (N, K) the community of each slot's robot
    labels: jax.Array  # (N,)
    counts: jax.Array  # (S,)
    centroid: jax.Array  # (S, 2)
    mean_vel: jax.Array  # (S, 2)
    mean_goal_dist: jax.Array  # (S,)
    radius: jax.Array  # (S,) largest member distance from the centroid
    spread: jax.Array  # (N,) each robot's distance from its centroid
    offsets: jax.Array  # (N, 2) each robot's formation offset d_i*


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


PAIR_COUNTS = ("collide", "collide_onset", "conflict", "conflict_onset", "upper_collide", "upper_collide_within",
               "upper_onset", "upper_onset_within", "upper_conflict", "upper_conflict_onset")


@struct.dataclass
class PairEvents:
    """The step's robot pairs in contact and in conflict, and which began this step, on the
    short-range candidates' slots (`pairs`, with `same` their community test)."""

    collide: jax.Array  # (N, K) bool
    conflict: jax.Array
    collide_onset: jax.Array
    conflict_onset: jax.Array
    pairs: neighbors.Candidates
    same: jax.Array  # (N, K) bool: the pair's robots are of one community
    counts: dict | None = None  # PAIR_COUNTS -> (N,) int32, from `pair_counts`
    nearest: jax.Array | None = None  # (N,) each robot's distance to its nearest robot (inf: none seen)

    def pair_counts(self) -> "PairEvents":
        """Per robot: its pairs of each kind (collide, ...) and, for the pair totals, those it
        counts (upper_*: each unordered pair once), in a few packed reductions."""
        later, on, same = self.pairs.later, self.collide_onset, self.same
        c = self.pairs.counts(self.collide, on, self.conflict, self.conflict_onset, self.collide & later,
                              self.collide & same & later, on & later, on & same & later, self.conflict & later,
                              self.conflict_onset & later)
        return self.replace(counts=dict(zip(PAIR_COUNTS, c.T)))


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
    """What a step's own metrics read (`episode.STEP_METRICS`)."""

    commands: Commands
    events: Events
    arrived_now: jax.Array  # (N,) bool
    arrived: jax.Array  # (N,) bool
    terms: dict  # reward.TERMS -> (N,)

