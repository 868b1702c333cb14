"""The world's parts of the run configuration: the scenario (arena, robots, regions, obstacles,
physics), the community layer (graph, labels, exchange, the Formula 2 reward), the control layer
(section 5) and the tabular state's discretizer, with the Literals that spell their named values.
`schema` puts them together with the learner and the loop into `RunConfig`.

This module needs neither brax nor MuJoCo nor JAX (JAX only to resolve 'auto' neighbours: `jax_backend`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Literal, Optional, get_args

import numpy as np
import tyro

from commq_mjx.checks import (
    Part,
    counts,
    flags,
    is_integer,
    is_number,
    nonnegative,
    one_of,
    positive,
    require,
    short,
    unit,
)
from commq_mjx.geometry import Obstacle, default_obstacles, scenario_names

INT32_MAX = 2**31 - 1  # step and episode counters are int32 on the device
# Far beyond any device (a world holds several N x N pair arrays: 40 GB each at this N), and low
# enough that the layout check's numpy arrays stay small (its time at this N: docs/BENCHMARKS.md,
# "Speed notes behind the code").
MAX_ROBOTS = 100_000

# The allowed values of each named setting, spelled once; the tuples are what checks and callers use.
# The scenarios registered when this module is imported (`layout.SCENARIOS`); the check reads the
# registry itself, so one registered later is accepted too (it is missing from --help only).
ScenarioName = Literal[scenario_names()]
FormationShape = Literal["line", "wedge", "grid", "circle"]
GoalAssignment = Literal["nearest", "index"]
ContactMode = Literal["none", "obstacles"]
MjxLayout = Literal["joint", "per_robot"]
NeighborMode = Literal["auto", "all_pairs", "grid"]
LabelSource = Literal["assigned", "detected"]
FormationReward = Literal["shaping", "penalty"]
ActionFrame = Literal["robot", "goal"]
Scheme = Literal["danger", "basic", "motion"]
SCENARIOS = get_args(ScenarioName)
FORMATION_SHAPES = get_args(FormationShape)
GOAL_ASSIGNMENTS = get_args(GoalAssignment)
CONTACT_MODES = get_args(ContactMode)
MJX_LAYOUTS = get_args(MjxLayout)
NEIGHBOR_MODES = get_args(NeighborMode)
LABEL_SOURCES = get_args(LabelSource)
FORMATION_REWARDS = get_args(FormationReward)
ACTION_FRAMES = get_args(ActionFrame)
SCHEMES = get_args(Scheme)

# scenario.neighbors "auto", per JAX backend: all pairs below this many robots per world, the grid
# from it on. The crossover at equal robots in total with the safety filter on is measured on each
# backend (docs/BENCHMARKS.md, "where scenario.neighbors auto switches"). The GPU's grid never won
# up to the largest size measured there, so it starts just above that size.
AUTO_GRID_FROM = {"cpu": 300, "gpu": 501}
# A backend not measured takes the CPU's cut, the rule every backend had before the GPU's.
AUTO_UNMEASURED = "cpu"


def jax_backend() -> str:
    """The JAX backend in use ('cpu', 'gpu', 'tpu'), which scenario.neighbors 'auto' is resolved
    against. JAX is imported here, not at the top: the config itself loads without it."""
    import jax

    return jax.default_backend()


def auto_neighbors(num_robots: int, backend: str) -> tuple[str, str]:
    """What scenario.neighbors 'auto' takes for `num_robots` robots per world on `backend`
    ('all_pairs' or 'grid'), and why in a few words: the backend's own cut (`AUTO_GRID_FROM`,
    measured: docs/BENCHMARKS.md), or the CPU's for a backend not measured."""
    measured = backend in AUTO_GRID_FROM
    cut = AUTO_GRID_FROM[backend if measured else AUTO_UNMEASURED]
    on = backend if measured else f"{backend}, not measured: the {AUTO_UNMEASURED}'s cut"
    choice = "grid" if num_robots >= cut else "all_pairs"
    return choice, f"auto on {on}: all_pairs below {cut} robots per world, grid from {cut} on"


@dataclasses.dataclass(frozen=True)
class ScenarioConfig(Part):
    """The world: arena, robots, communities' regions, obstacles and physics settings."""

    name: Annotated[ScenarioName, short("--scenario")] = "crossing"
    """Named layout of deployment and goal regions (`layout.SCENARIOS`): 'formation' (parallel
    paths), 'crossing' (every community's path crosses the arena centre; default) or 'dense' (a
    tighter ring whose paths cross pairwise off-centre)."""
    num_robots: Annotated[int, short("--num-robots")] = 30
    """Robots in each world (the paper uses 20-40)."""
    num_communities: Annotated[int, short("--num-communities")] = 3
    """Task communities (the paper uses 3-5); robots are split between them as evenly as possible."""
    arena_size: Annotated[Optional[float], short("--arena-size")] = None
    """Side of the square arena in metres; None: 50 m (Table 1) up to 40 robots, and
    50 * sqrt(num_robots / 40) beyond, so the density stays that of the paper's largest setting."""
    max_speed: float = 1.0
    """Largest linear speed |v| in m/s."""
    max_turn_rate: float = 1.0
    """Largest angular speed |omega| in rad/s."""
    decision_dt: float = 0.1
    """Seconds between decisions (one env step)."""
    episode_steps: Annotated[Optional[int], short("--episode-steps")] = None
    """Decisions per episode before the time limit truncates it; None (default): derived from the
    layout, ceil(time_limit_factor * longest start-to-goal distance / max_speed / decision_dt)
    (`layout.episode_limit`; 1571 decisions = 157 s at 40 robots / 5 communities crossing)."""
    time_limit_factor: float = 3.5
    """c of the derived time limit: the episode lasts c times the longest straight-line travel at
    full speed (how 3.5 was chosen: docs/CONTROL.md, "Episode length")."""
    robot_radius: float = 0.3
    """Robot disc radius in metres; two robots closer than twice this have collided."""
    comm_range: float = 8.0
    """Communication range in metres: robots closer than this share a link."""
    safety_distance: float = 1.5
    """Robots of different communities closer than this are in conflict."""
    goal_radius: float = 0.5
    """A robot within this distance of its goal has arrived (and parks)."""
    region_half_size: Annotated[Optional[float], short("--region-half-size")] = None
    """Half side of each square deployment region, in metres; None: 5 m, grown with
    sqrt(robots per community / 14) beyond 14 robots per community."""
    formation_shape: FormationShape = "grid"
    """Shape each community keeps: 'line', 'wedge', 'grid' or 'circle'."""
    formation_spacing: float = 2.0
    """Distance between neighbouring places of a formation, in metres."""
    goal_assignment: GoalAssignment = "nearest"
    """How each community's goal places (its formation at the goal) are given to its robots at
    reset: 'nearest' minimises the community's total straight-line travel (greedy assignment
    improved by swaps, never worse than index order), 'index' gives place k to the k-th robot."""
    obstacles: Annotated[Optional[tuple[Obstacle, ...]], tyro.conf.Suppress] = None
    """Static obstacles (set them in a config file); None gives four boxes around the centre."""
    contact_mode: Annotated[ContactMode, short("--contact-mode")] = "none"
    """'none': MJX computes no contacts (fast; collisions are measured from distances);
    'obstacles': robot-obstacle and robot-wall contacts are simulated. Robot-robot contacts are
    never simulated."""
    mjx_layout: MjxLayout = "per_robot"
    """'per_robot' (default): N one-robot MJX models vmapped, coupled only through JAX; 'joint':
    one MJX model holding all N robots. Same dynamics; the timings of both: docs/BENCHMARKS.md,
    "World step"."""
    substeps: int = 1
    """MJX steps per decision; the unicycle command is re-aimed along the current heading at each."""
    neighbors: Annotated[NeighborMode, short("--neighbors")] = "auto"
    """How pairwise quantities (graph, percepts, conflicts, collisions, safety filter, steering,
    formation repulsion) find their pairs: 'all_pairs' (every pair, O(N^2): the reference),
    'grid' (uniform grids whose cells are at least as wide as the ranges they serve, O(N K): the
    same results while no cell overflows; env/grid_overflow counts robots left out) or 'auto'
    (default): all_pairs below the crossover measured on the JAX backend the run uses, the grid
    from it on (`config.AUTO_GRID_FROM`): on the CPU all_pairs below 300 robots, grid from 300
    on; on a GPU all_pairs up to 500 robots, grid above; other backends take the CPU's
    (docs/BENCHMARKS.md, "where scenario.neighbors auto switches"). The start line and the end of
    --print-config and run.yaml say which it took and why. On the grid the nearest-robot percept
    and env/min_separation see robots within the communication range."""
    grid_cell_capacity: int = 16
    """grid: robots one cell of the communication-range grid holds (a robot's candidates are the
    9 cells around it: 9x this many slots). Robots beyond it drop out of the graph, its metrics,
    the exchange and the nearest-robot percept beyond the short range (not out of the filter).
    How full cells get: docs/BENCHMARKS.md, "Cell capacities"."""
    grid_near_capacity: int = 12
    """grid: robots one cell of the short-range grid holds (filter, steering, repulsion,
    collisions, conflicts, nearest robot; cells as wide as the longest of those ranges, the
    filter's counted up to where a pair can bind it, 2.22 m by default). A robot beyond it is
    invisible to its neighbours' safety filter: keep env/grid_overflow_near at 0. Discs kept
    2r + margin apart fit at most 16 in such a cell (how full they get: docs/BENCHMARKS.md,
    "Cell capacities")."""

    def _normalize(self):
        if isinstance(self.obstacles, list):
            object.__setattr__(self, "obstacles", tuple(self.obstacles))

    # Sizes left at None scale with the robot count; these are the values in use.
    @property
    def arena(self) -> float:
        """The arena side in metres (arena_size, or its default for this many robots)."""
        if self.arena_size is not None:
            return float(self.arena_size)
        n = self.num_robots if is_integer(self.num_robots) and self.num_robots > 0 else 40
        return 50.0 * max(1.0, math.sqrt(n / 40))

    @property
    def region_half(self) -> float:
        """Half side of the deployment regions in metres (region_half_size, or its default)."""
        if self.region_half_size is not None:
            return float(self.region_half_size)
        ok = is_integer(self.num_robots) and is_integer(self.num_communities) and self.num_communities > 0
        per = math.ceil(self.num_robots / self.num_communities) if ok else 14
        return 5.0 * max(1.0, math.sqrt(per / 14))

    @property
    def neighbor_structure(self) -> str:
        """The neighbour structure in use: 'all_pairs' or 'grid' (neighbors, 'auto' resolved now,
        on the backend in use: `neighbor_choice`)."""
        return self.neighbor_choice()[0]

    def neighbor_choice(self, backend: str | None = None) -> tuple[str, str]:
        """(structure, why): neighbors as given, or 'auto' resolved by the robot count against
        the cut of `backend` (default: the JAX backend in use now; `auto_neighbors`)."""
        if self.neighbors != "auto":
            return self.neighbors, "scenario.neighbors"
        n = self.num_robots if is_integer(self.num_robots) else 0
        return auto_neighbors(n, jax_backend() if backend is None else backend)

    @property
    def obstacle_set(self) -> tuple[Obstacle, ...]:
        """The obstacles in use (obstacles, or the scenario's own: `layout.SCENARIOS`)."""
        return default_obstacles(self) if self.obstacles is None else self.obstacles

    def _check(self):
        one_of(self, "name", scenario_names())
        counts(self, ("num_communities",))
        require(is_integer(self.num_robots) and max(2, self.num_communities) <= self.num_robots <= MAX_ROBOTS,
                "num_robots", self.num_robots,
                f"an integer in [max(2, num_communities={self.num_communities}), {MAX_ROBOTS}]")
        for name in ("arena_size", "region_half_size"):
            v = getattr(self, name)
            require(v is None or (is_number(v) and v > 0), name, v, "None or a finite number > 0")
        positive(self, ("max_speed", "max_turn_rate", "decision_dt", "robot_radius", "comm_range",
                        "safety_distance", "goal_radius", "formation_spacing"))
        require(self.episode_steps is None
                or (is_integer(self.episode_steps) and 1 <= self.episode_steps <= INT32_MAX), "episode_steps",
                self.episode_steps, f"None (derived from the layout) or an integer in [1, {INT32_MAX}]")
        positive(self, ("time_limit_factor",))
        require(is_integer(self.substeps) and 1 <= self.substeps <= 50, "substeps", self.substeps,
                "an integer in [1, 50]")
        one_of(self, "contact_mode", CONTACT_MODES)
        one_of(self, "mjx_layout", MJX_LAYOUTS)
        one_of(self, "neighbors", NEIGHBOR_MODES)
        counts(self, ("grid_cell_capacity", "grid_near_capacity"))
        one_of(self, "formation_shape", FORMATION_SHAPES)
        one_of(self, "goal_assignment", GOAL_ASSIGNMENTS)
        require(self.robot_radius * 4 < self.arena, "robot_radius", self.robot_radius,
                f"< arena_size/4 = {self.arena / 4}")
        require(self.formation_spacing > 2 * self.robot_radius, "formation_spacing", self.formation_spacing,
                f"> 2*robot_radius = {2 * self.robot_radius}")
        require(self.obstacles is None or (isinstance(self.obstacles, tuple)
                                           and all(isinstance(o, Obstacle) for o in self.obstacles)),
                "obstacles", self.obstacles, "None or a tuple of Obstacle")

    @property
    def community_sizes(self) -> tuple[int, ...]:
        n, k = self.num_robots, self.num_communities
        return tuple(n // k + (1 if c < n % k else 0) for c in range(k))

    @property
    def assigned_labels(self) -> np.ndarray:
        return np.repeat(np.arange(self.num_communities), self.community_sizes).astype(np.int32)


@dataclasses.dataclass(frozen=True)
class CommunityConfig(Part):
    """The community layer: communication graph, labels, exchange and the Formula 2 reward."""

    lam: Annotated[float, short("--lam")] = 0.4
    """Community reward weight lambda >= 0 in r = r_ind + lambda * r_com (paper: 0.3-0.6)."""
    community_reward: Optional[bool] = None
    """Add lambda * r_com to the reward. None (default): exactly when the learner sees the
    community state, so the independent baseline learns from r_ind alone."""
    label_source: Annotated[LabelSource, short("--label-source")] = "assigned"
    """'assigned': task communities from the scenario; 'detected': modularity-based detection on
    the communication graph inside the jitted step, warm-started from the previous labels."""
    detect_every: int = 10
    """Run community detection every k steps (k >= 1)."""
    detect_iters: int = 8
    """Local-moving sweeps per detection (each sweep moves about half the robots)."""
    exchange_every: int = 10
    """Communities exchange aggregates (centroid, velocity, radius, priority) over bridges every k steps."""
    link_drop_prob: float = 0.0
    """Probability that an in-range link is dropped at a step (robustness runs); in [0, 1)."""
    w_progress: float = 1.0
    """r_ind: reward per metre of progress toward the goal."""
    arrival_bonus: float = 5.0
    """r_ind: one-off reward when the robot reaches its goal."""
    collision_penalty: float = 2.0
    """r_ind: penalty at each collision onset (the step the robot's disc starts to overlap
    another's): 20 steps of full-speed progress."""
    overlap_penalty: float = 0.1
    """r_ind: penalty per step while the robot overlaps another robot."""
    near_miss_penalty: float = 0.05
    """r_ind: penalty per step, graded: near_miss_penalty * (1 - gap / near_miss_gap) for the nearest
    robot within near_miss_gap (surface gap), of any community."""
    near_miss_gap: float = 0.5
    """Metres (surface gap) within which a neighbour counts as a near miss."""
    obstacle_penalty: float = 0.5
    """r_ind: penalty per step while the robot touches an obstacle or a wall."""
    time_cost: float = 0.01
    """r_ind: cost per step until the robot arrives."""
    filter_penalty: float = 0.05
    """r_ind: penalty per step per unit of speed the safety filter took away (fraction of
    max_speed), when the filter is on."""
    formation_reward: FormationReward = "shaping"
    """r_com formation term: 'shaping' = gamma Phi(s') - Phi(s) with Phi = -w_formation * deviation
    (potential-based, so it cannot change which policy reaches goals best); 'penalty' =
    -w_formation * deviation every step (the earlier form)."""
    w_formation: float = 0.05
    """r_com: weight per metre of deviation from the robot's formation place (capped at 10 m).
    The weights tried: docs/ABLATIONS.md, "The community reward under the safety filter"."""
    cohesion_radius: float = 6.0
    """r_com: robots farther than this from their community centroid are penalised."""
    w_cohesion: float = 0.05
    """r_com: penalty per step per metre beyond cohesion_radius."""
    conflict_penalty: float = 0.5
    """r_com: penalty at each conflict onset (a robot of another community comes within the
    safety distance)."""
    conflict_step_penalty: float = 0.0
    """r_com: penalty per step while a robot of another community is within the safety distance."""

    def adds_community_reward(self, state: str) -> bool:
        """Whether a learner seeing `state` gets lambda * r_com: `community_reward`, or by default
        exactly when it sees the community state."""
        return state == "community" if self.community_reward is None else self.community_reward

    def _check(self):
        nonnegative(self, ("lam",))
        require(self.community_reward is None or isinstance(self.community_reward, bool), "community_reward",
                self.community_reward, "True, False or None")
        one_of(self, "label_source", LABEL_SOURCES)
        counts(self, ("detect_every", "detect_iters", "exchange_every"))
        unit(self, ("link_drop_prob",), hi_open=True)
        nonnegative(self, ("w_progress", "arrival_bonus", "collision_penalty", "overlap_penalty",
                           "near_miss_penalty", "obstacle_penalty", "time_cost", "filter_penalty", "w_formation",
                           "w_cohesion", "conflict_penalty", "conflict_step_penalty"))
        positive(self, ("cohesion_radius", "near_miss_gap"))
        one_of(self, "formation_reward", FORMATION_REWARDS)


@dataclasses.dataclass(frozen=True)
class ControlConfig(Part):
    """Motion control and coordination (paper section 5): the formation-keeping term, the safety
    filter and the exchange of community aggregates, each switched on and off here. The defaults
    are the full layer a run trains with (`RunConfig().control`); `ControlConfig.off()` is the
    learner alone."""

    formation_blend: Annotated[float, short("--formation-blend")] = 0.1
    """beta in [0, 1]: command = (1 - beta) * learned + beta * formation-keeping term; 0 = off."""
    formation_gain: float = 0.5
    """1/s: gain of the formation term on the error between a robot's projected point and its place."""
    projection_distance: float = 0.2
    """Metres ahead of the robot centre of the point the formation term steers (si-to-unicycle map)."""
    formation_repulsion: float = 0.5
    """m/s: the formation term's push away from members of the robot's community closer than
    repulsion_range (0 = none), so that keeping formation never drives two members together."""
    repulsion_range: float = 1.0
    """Metres (surface gap) within which the formation term repels community members."""
    safety_filter: Annotated[bool, short("--safety-filter")] = True
    """Discrete-time barrier filter on robot pairs, obstacles and walls (see `control.safety_filter`)."""
    safety_margin: float = 0.1
    """Metres the filter keeps between robot discs (and between a disc and an obstacle or wall)."""
    barrier_rate: float = 0.5
    """The barrier rate k in (0, 1]: each step a barrier value may shrink by at most this fraction
    (the discrete-time control barrier condition h' >= (1 - k) h)."""
    yield_share: float = 0.2
    """Share in (0, 0.5] of a pair's barrier budget left to the robot whose community yields."""
    yield_turn: float = 1.0
    """A robot the filter holds back by a pair turns right at this fraction of max_turn_rate, and
    asks for at least this fraction of max_speed (which the filter then bounds), for a while."""
    yield_steps: int = 0
    """Steps a keep-right manoeuvre lasts after the robot is no longer held back (hysteresis);
    0 = only while held back."""
    sensing_range: float = 3.0
    """Metres within which a robot sees another for the filter's pairwise constraints."""
    max_wait: int = 30
    """Steps a robot held back by a robot of a community with priority over its own waits (takes
    the filter's speed, keeps its course) before it keeps right instead (a bounded hold); 0 =
    never wait."""
    steer_gain: float = 1.0
    """rad/s: with the filter on, each robot turns away from the robots ahead of it within
    steer_range (keeping right of one dead ahead) before the filter has to brake; 0 = off
    (with and without it: docs/CONTROL.md, "Liveness, measured")."""
    steer_range: float = 1.5
    """Metres (surface gap) within which robots ahead are steered away from."""
    action_frame: Annotated[ActionFrame, short("--action-frame")] = "robot"
    """Frame of the discrete turn levels: 'robot' (default): turn rates (-1, -0.5, 0, 0.5, 1) x
    max_turn_rate; 'goal': heading targets 0, +-45 and +-90 degrees off the goal bearing, tracked
    at 2 rad/s per rad (`control.goal_frame_command`). The speed levels are the same."""
    exchange: Annotated[bool, short("--exchange")] = True
    """Communities exchange aggregates over bridges; False: no community ever hears of another."""

    @classmethod
    def off(cls, **fields) -> "ControlConfig":
        """The learner alone: no formation term, no safety filter (the exchange of aggregates
        stays, as it only informs); `fields` on top."""
        return cls(**{"formation_blend": 0.0, "safety_filter": False, **fields})

    def _check(self):
        unit(self, ("formation_blend",))
        positive(self, ("formation_gain", "projection_distance", "sensing_range", "steer_range", "repulsion_range"))
        nonnegative(self, ("formation_repulsion",))
        nonnegative(self, ("steer_gain",))
        nonnegative(self, ("safety_margin",))
        unit(self, ("barrier_rate",), lo_open=True)
        require(is_number(self.yield_share) and 0.0 < self.yield_share <= 0.5, "yield_share", self.yield_share,
                "in (0, 0.5]")
        # Two robots may disagree on who yields (stale aggregates); both then take the larger share,
        # and the pair's barrier still cannot go negative while 2 * k * (1 - yield_share) <= 1.
        require(2 * self.barrier_rate * (1 - self.yield_share) <= 1.0, "barrier_rate", self.barrier_rate,
                f"<= 1 / (2 * (1 - yield_share)) = {1 / (2 * (1 - self.yield_share)):.3f}")
        unit(self, ("yield_turn",))
        counts(self, ("yield_steps", "max_wait"), low=0)
        flags(self, ("safety_filter", "exchange"))
        one_of(self, "action_frame", ACTION_FRAMES)


@dataclasses.dataclass(frozen=True)
class DiscretizerConfig(Part):
    """Bins that turn s_i into one Q-table index (`features.discretize` documents each digit)."""

    scheme: Scheme = "danger"
    """'danger' (default): goal bearing and distance, a hazard digit that grades the gap to the
    nearest robot or obstacle and says whether that robot is closing in, whether the safety
    filter is holding the robot back, and (community state) one compact community cue.
    'basic': the earlier state (goal bearing and distance, hazard side; formation-place sector
    and other-community side), kept for ablations.
    'motion': danger's goal, hazard grade and filter, plus the robot's own speed and turn-rate
    levels, the nearest robot's bearing in `robot_sectors` sectors, and a community digit that
    says whether the community moves along my heading and whether another one closes in."""
    goal_sectors: int = 8
    """Sectors of the goal bearing, centred on straight ahead."""
    goal_dist_edges: tuple[float, ...] = (1.0, 3.0, 10.0)
    """Metres at which the goal-distance digit changes (ascending)."""
    hazard_gap: float = 1.0
    """Metres: an obstacle, wall or robot closer than this (surface to surface) is a hazard."""
    close_gap: float = 0.3
    """danger: metres below which a hazard is 'close' rather than 'near' (the graded gap)."""
    closing_speed: float = 0.1
    """danger: m/s at which the nearest robot counts as closing in (relative speed along the line)."""
    place_tolerance: float = 1.0
    """Metres: a robot nearer its formation place than this is at its place."""
    alert_margin: float = 3.0
    """Metres beyond another community's radius within which that community is reported."""
    speed_edges: tuple[float, ...] = (0.25, 0.75)
    """motion: m/s at which the own-speed digit changes (ascending; (0.25, 0.75) splits the
    action set's speed levels 0, 0.5 and 1 of max_speed 1; none: no speed levels)."""
    turn_edge: Optional[float] = 0.25
    """motion: rad/s beyond which the robot counts as turning right or left; None: no turn digit."""
    robot_sectors: int = 6
    """motion: equal sectors of the nearest robot hazard's bearing, counter-clockwise from
    straight ahead (so the first is ahead-left and the last ahead-right)."""
    community_speed: float = 0.25
    """motion: m/s of the community's mean velocity along my heading at which it counts as moving
    with me."""

    def _normalize(self):
        object.__setattr__(self, "goal_dist_edges", tuple(self.goal_dist_edges))
        object.__setattr__(self, "speed_edges", tuple(self.speed_edges))

    def _check(self):
        one_of(self, "scheme", SCHEMES)
        counts(self, ("goal_sectors",), low=2)
        e = self.goal_dist_edges
        require(len(e) >= 1 and all(is_number(x) and x > 0 for x in e) and list(e) == sorted(set(e)),
                "goal_dist_edges", e, "one or more ascending positive distances")
        positive(self, ("hazard_gap", "close_gap", "closing_speed", "place_tolerance", "alert_margin",
                        "community_speed"))
        if self.turn_edge is not None:
            positive(self, ("turn_edge",))
        e = self.speed_edges
        require(all(is_number(x) and x > 0 for x in e) and list(e) == sorted(set(e)),
                "speed_edges", e, "ascending positive speeds")
        counts(self, ("robot_sectors",), low=2)
        require(self.close_gap < self.hazard_gap, "close_gap", self.close_gap, f"< hazard_gap={self.hazard_gap}")
