"""Scenario and community configuration: frozen, hashable, validated on construction.

Defaults follow the paper's Table 1 (50 m x 50 m arena, 30 robots, 3 communities, v <= 1 m/s,
omega <= 1 rad/s, decisions every 0.1 s, lambda in 0.3-0.6).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

SCENARIOS = ("formation", "crossing", "dense")
CONTACT_MODES = ("none", "obstacles")
MJX_LAYOUTS = ("joint", "per_robot")
OBSTACLE_KINDS = ("box", "sphere", "capsule")
FORMATION_SHAPES = ("line", "wedge", "grid", "circle")
LABEL_SOURCES = ("assigned", "detected")


def _fail(field: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{field}={value!r} is invalid: allowed {allowed}")


def _require(ok: bool, field: str, value: Any, allowed: str) -> None:
    if not ok:
        _fail(field, value, allowed)


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A static obstacle in the plane.

    kind: 'box' (axis-aligned, `size` = half extents (hx, hy)), 'sphere' (`size` = (radius,)),
      or 'capsule' (a horizontal stadium: segment from `center - (hx, 0)` to `center + (hx, 0)`,
      `size` = (hx, radius)).
    """

    kind: str
    center: tuple[float, float]
    size: tuple[float, ...]

    def __post_init__(self):
        _require(self.kind in OBSTACLE_KINDS, "obstacle.kind", self.kind, f"one of {OBSTACLE_KINDS}")
        _require(len(self.center) == 2, "obstacle.center", self.center, "a pair (x, y)")
        n = {"box": 2, "sphere": 1, "capsule": 2}[self.kind]
        _require(
            len(self.size) == n and all(s > 0 for s in self.size),
            "obstacle.size",
            self.size,
            f"{n} positive number(s) for a {self.kind}",
        )
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "size", tuple(float(s) for s in self.size))


def default_obstacles(arena_size: float) -> tuple[Obstacle, ...]:
    """Four boxes around the arena centre, where the default scenarios' paths meet."""
    c, d, h = arena_size / 2, 0.12 * arena_size, 0.03 * arena_size
    return tuple(Obstacle("box", (c + sx * d, c + sy * d), (h, h)) for sx in (-1, 1) for sy in (-1, 1))


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """The world: arena, robots, communities' regions, obstacles and physics settings."""

    scenario: str = "crossing"
    """Named layout of deployment and goal regions: 'formation' (parallel paths), 'crossing'
    (every community's path crosses the arena centre; default) or 'dense' (a tighter ring whose
    paths cross pairwise off-centre)."""
    num_robots: int = 30
    """Robots in each world (the paper uses 20-40)."""
    num_communities: int = 3
    """Task communities (the paper uses 3-5); robots are split between them as evenly as possible."""
    arena_size: float = 50.0
    """Side of the square arena in metres."""
    max_speed: float = 1.0
    """Largest linear speed |v| in m/s."""
    max_turn_rate: float = 1.0
    """Largest angular speed |omega| in rad/s."""
    decision_dt: float = 0.1
    """Seconds between decisions (one env step)."""
    episode_steps: int = 600
    """Decisions per episode before the time limit truncates it."""
    robot_radius: float = 0.3
    """Robot disc radius in metres; two robots closer than twice this have collided."""
    comm_range: float = 8.0
    """Communication range in metres: robots closer than this share a link."""
    safety_distance: float = 1.5
    """Robots of different communities closer than this are in conflict."""
    goal_radius: float = 0.5
    """A robot within this distance of its goal has arrived (and parks)."""
    region_half_size: float = 5.0
    """Half side of each square deployment region, in metres."""
    formation_shape: str = "grid"
    """Shape each community keeps: 'line', 'wedge', 'grid' or 'circle'."""
    formation_spacing: float = 2.0
    """Distance between neighbouring places of a formation, in metres."""
    obstacles: tuple[Obstacle, ...] | None = None
    """Static obstacles; None gives four boxes around the centre (`default_obstacles`)."""
    contact_mode: str = "none"
    """'none': MJX computes no contacts (fast; collisions are measured from distances);
    'obstacles': robot-obstacle and robot-wall contacts are simulated. Robot-robot contacts are
    never simulated."""
    mjx_layout: str = "per_robot"
    """'per_robot' (default): N one-robot MJX models vmapped, coupled only through JAX; 'joint':
    one MJX model holding all N robots. Same dynamics; per_robot measured 2.5x faster on an H100
    (docs/BENCHMARKS.md)."""
    substeps: int = 1
    """MJX steps per decision; the unicycle command is re-aimed along the current heading at each."""

    def __post_init__(self):
        _require(self.scenario in SCENARIOS, "scenario", self.scenario, f"one of {SCENARIOS}")
        _require(
            isinstance(self.num_communities, int) and self.num_communities >= 1,
            "num_communities", self.num_communities, "an integer >= 1",
        )
        _require(
            isinstance(self.num_robots, int) and self.num_robots >= max(2, self.num_communities),
            "num_robots", self.num_robots,
            f"an integer >= max(2, num_communities={self.num_communities})",
        )
        for name in ("arena_size", "max_speed", "max_turn_rate", "decision_dt", "robot_radius",
                     "comm_range", "safety_distance", "goal_radius", "region_half_size",
                     "formation_spacing"):
            v = getattr(self, name)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, name, v,
                     "a finite number > 0")
        _require(isinstance(self.episode_steps, int) and self.episode_steps >= 1,
                 "episode_steps", self.episode_steps, "an integer >= 1")
        _require(isinstance(self.substeps, int) and 1 <= self.substeps <= 50,
                 "substeps", self.substeps, "an integer in [1, 50]")
        _require(self.contact_mode in CONTACT_MODES, "contact_mode", self.contact_mode,
                 f"one of {CONTACT_MODES}")
        _require(self.mjx_layout in MJX_LAYOUTS, "mjx_layout", self.mjx_layout, f"one of {MJX_LAYOUTS}")
        _require(self.formation_shape in FORMATION_SHAPES, "formation_shape",
                 self.formation_shape, f"one of {FORMATION_SHAPES}")
        _require(self.robot_radius * 4 < self.arena_size, "robot_radius", self.robot_radius,
                 f"< arena_size/4 = {self.arena_size / 4}")
        _require(self.formation_spacing > 2 * self.robot_radius, "formation_spacing",
                 self.formation_spacing, f"> 2*robot_radius = {2 * self.robot_radius}")
        if self.obstacles is None:
            object.__setattr__(self, "obstacles", default_obstacles(self.arena_size))
        else:
            obs = tuple(self.obstacles)
            _require(all(isinstance(o, Obstacle) for o in obs), "obstacles", self.obstacles,
                     "a tuple of Obstacle")
            object.__setattr__(self, "obstacles", obs)
        # Geometry checks need the derived layout; they raise naming the field at fault.
        layout = scenario_layout(self)
        for k, (c, h) in enumerate(zip(layout.deploy_centers, layout.deploy_half)):
            _require(np.all(c - h >= self.robot_radius) and np.all(c + h <= self.arena_size - self.robot_radius),
                     "region_half_size", self.region_half_size,
                     f"small enough that community {k}'s deployment region lies inside the arena")
        slots = placement_slots(self, layout)
        for k, n in enumerate(self.community_sizes):
            _require(len(slots[k]) >= n, "num_robots", self.num_robots,
                     f"at most what the regions hold: community {k} needs {n} places, its "
                     f"region has {len(slots[k])} clear of obstacles (raise region_half_size or "
                     f"lower robot_radius)")
        goals = static_goals(self, layout)
        clear = obstacle_clearance_np(self, goals)
        inside = np.all((goals >= self.robot_radius) & (goals <= self.arena_size - self.robot_radius), axis=1)
        _require(bool(np.all(inside)), "formation_spacing", self.formation_spacing,
                 "small enough that every robot's goal lies inside the arena")
        _require(bool(np.all(clear > self.robot_radius)), "obstacles", "(layout)",
                 "a layout that leaves every robot's goal clear of obstacles")

    @property
    def community_sizes(self) -> tuple[int, ...]:
        n, k = self.num_robots, self.num_communities
        return tuple(n // k + (1 if c < n % k else 0) for c in range(k))

    @property
    def assigned_labels(self) -> np.ndarray:
        return np.repeat(np.arange(self.num_communities), self.community_sizes).astype(np.int32)


@dataclasses.dataclass(frozen=True)
class CommunityConfig:
    """The community-aware layer: communication graph, labels, Formula 1 state and Formula 2 reward."""

    aware: bool = True
    """True: community-aware state and reward. False: the independent baseline (community part of
    the state dropped and lambda treated as 0), the one switch between the two methods."""
    lam: float = 0.4
    """Community reward weight lambda >= 0 in r = r_ind + lambda * r_com (paper: 0.3-0.6)."""
    label_source: str = "assigned"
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
    # Reward weights (Formula 2 terms).
    w_progress: float = 1.0
    """r_ind: reward per metre of progress toward the goal."""
    arrival_bonus: float = 5.0
    """r_ind: one-off reward when the robot reaches its goal."""
    collision_penalty: float = 0.5
    """r_ind: penalty per step while the robot overlaps another robot."""
    obstacle_penalty: float = 0.5
    """r_ind: penalty per step while the robot touches an obstacle or a wall."""
    time_cost: float = 0.01
    """r_ind: cost per step until the robot arrives."""
    w_formation: float = 0.05
    """r_com: penalty per metre of deviation from the robot's formation place."""
    cohesion_radius: float = 6.0
    """r_com: robots farther than this from their community centroid are penalised."""
    w_cohesion: float = 0.05
    """r_com: penalty per metre beyond cohesion_radius."""
    conflict_penalty: float = 0.2
    """r_com: penalty per step while a robot of another community is within the safety distance."""

    def __post_init__(self):
        _require(isinstance(self.aware, bool), "aware", self.aware, "True or False")
        _require(isinstance(self.lam, (int, float)) and math.isfinite(self.lam) and self.lam >= 0,
                 "lam", self.lam, "a finite number >= 0")
        _require(self.label_source in LABEL_SOURCES, "label_source", self.label_source,
                 f"one of {LABEL_SOURCES}")
        for name in ("detect_every", "detect_iters", "exchange_every"):
            v = getattr(self, name)
            _require(isinstance(v, int) and v >= 1, name, v, "an integer >= 1")
        _require(0.0 <= self.link_drop_prob < 1.0, "link_drop_prob", self.link_drop_prob, "in [0, 1)")
        for name in ("w_progress", "arrival_bonus", "collision_penalty", "obstacle_penalty",
                     "time_cost", "w_formation", "w_cohesion", "conflict_penalty"):
            v = getattr(self, name)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, name, v,
                     "a finite number >= 0")
        _require(self.cohesion_radius > 0, "cohesion_radius", self.cohesion_radius, "a number > 0")

    @property
    def effective_lam(self) -> float:
        return float(self.lam) if self.aware else 0.0


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Motion control and coordination (paper section 5): the formation-keeping term, the safety
    filter and the exchange of community aggregates, each switched on and off here."""

    formation_blend: float = 0.0
    """beta in [0, 1]: command = (1 - beta) * learned + beta * formation-keeping term; 0 = off."""
    formation_gain: float = 0.5
    """1/s: gain of the formation term on the error between a robot's projected point and its place."""
    projection_distance: float = 0.2
    """Metres ahead of the robot centre of the point the formation term steers (si-to-unicycle map)."""
    safety_filter: bool = False
    """Discrete-time barrier filter on robot pairs, obstacles and walls (see `control.safety_filter`)."""
    safety_margin: float = 0.1
    """Metres the filter keeps between robot discs (and between a disc and an obstacle or wall)."""
    barrier_rate: float = 0.5
    """gamma in (0, 1]: each step a barrier value may shrink by at most this fraction."""
    yield_share: float = 0.2
    """Share in (0, 0.5] of a pair's barrier budget left to the robot whose community yields."""
    yield_turn: float = 1.0
    """A robot the filter holds back by a pair turns right at this fraction of max_turn_rate, and
    asks for at least this fraction of max_speed (which the filter then bounds), for a while."""
    yield_steps: int = 0
    """Steps a keep-right manoeuvre lasts after the robot is no longer held back (hysteresis);
    0 = only while held back. Measured with a goal-seeking policy, 30 robots crossing: 0 lets 81 %
    arrive in 60 s, 20 only 16 %; 20 unjams more formation assemblies (docs/CONTROL.md)."""
    sensing_range: float = 3.0
    """Metres within which a robot sees another for the filter's pairwise constraints."""
    exchange: bool = True
    """Communities exchange aggregates over bridges; False: no community ever hears of another."""

    def __post_init__(self):
        for name in ("formation_blend", "formation_gain", "projection_distance", "safety_margin",
                     "barrier_rate", "yield_share", "yield_turn", "sensing_range"):
            v = getattr(self, name)
            _require(isinstance(v, (int, float)) and math.isfinite(v), name, v, "a finite number")
        _require(0.0 <= self.formation_blend <= 1.0, "formation_blend", self.formation_blend, "in [0, 1]")
        _require(self.formation_gain > 0, "formation_gain", self.formation_gain, "a number > 0")
        _require(self.projection_distance > 0, "projection_distance", self.projection_distance, "a number > 0")
        _require(self.safety_margin >= 0, "safety_margin", self.safety_margin, "a number >= 0")
        _require(0.0 < self.barrier_rate <= 1.0, "barrier_rate", self.barrier_rate, "in (0, 1]")
        _require(0.0 < self.yield_share <= 0.5, "yield_share", self.yield_share, "in (0, 0.5]")
        # Two robots may disagree on who yields (stale aggregates); both then take the larger share,
        # and the pair's barrier still cannot go negative while 2 * gamma * (1 - yield_share) <= 1.
        _require(2 * self.barrier_rate * (1 - self.yield_share) <= 1.0, "barrier_rate", self.barrier_rate,
                 f"<= 1 / (2 * (1 - yield_share)) = {1 / (2 * (1 - self.yield_share)):.3f}")
        _require(0.0 <= self.yield_turn <= 1.0, "yield_turn", self.yield_turn, "in [0, 1]")
        _require(self.sensing_range > 0, "sensing_range", self.sensing_range, "a number > 0")
        _require(isinstance(self.yield_steps, int) and self.yield_steps >= 0, "yield_steps",
                 self.yield_steps, "an integer >= 0")
        for name in ("safety_filter", "exchange"):
            _require(isinstance(getattr(self, name), bool), name, getattr(self, name), "True or False")

    def check_against(self, scenario: "ScenarioConfig") -> None:
        """Pairs farther apart than the sensing range must be unable to touch within one step."""
        need = 2 * scenario.robot_radius + self.safety_margin + 2 * scenario.max_speed * scenario.decision_dt
        _require(not self.safety_filter or self.sensing_range >= need, "sensing_range", self.sensing_range,
                 f">= 2*robot_radius + safety_margin + 2*max_speed*decision_dt = {need:.3f}")


def split_overrides(bases=(None, None, None), **kwargs) -> tuple[ScenarioConfig, CommunityConfig, ControlConfig]:
    """The three configs from flat keywords (as `brax.envs.get_environment` passes them), each
    built afresh or, where `bases` gives one, as that config with the keywords' fields replaced."""
    groups = [ScenarioConfig, CommunityConfig, ControlConfig]
    names = [{f.name for f in dataclasses.fields(g)} for g in groups]
    allowed = set().union(*names)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}: allowed {sorted(allowed)}")
    out = []
    for g, n, base in zip(groups, names, bases):
        mine = {k: v for k, v in kwargs.items() if k in n}
        out.append(g(**mine) if base is None else dataclasses.replace(base, **mine))
    return tuple(out)


# ----------------------------------------------------------------------------- static geometry
# Everything below is host-side numpy, computed once per config.


@dataclasses.dataclass(frozen=True)
class Layout:
    deploy_centers: np.ndarray  # (K, 2)
    deploy_half: np.ndarray  # (K, 2)
    goal_centers: np.ndarray  # (K, 2)
    travel_heading: np.ndarray  # (K,) direction from deployment to goal


def scenario_layout(cfg: ScenarioConfig) -> Layout:
    k, L = cfg.num_communities, cfg.arena_size
    c = np.array([L / 2, L / 2])
    if cfg.scenario == "formation":
        ys = L * (np.arange(k) + 0.5) / k
        deploy = np.stack([np.full(k, 0.14 * L), ys], 1)
        goal = np.stack([np.full(k, 0.86 * L), ys], 1)
        half = min(cfg.region_half_size, L / (2 * k) - 2 * cfg.robot_radius)
    else:
        radius = 0.36 * L if cfg.scenario == "crossing" else 0.28 * L
        ang = 2 * np.pi * np.arange(k) / k
        turn = np.pi if cfg.scenario == "crossing" else np.pi + np.pi / max(k, 2)
        deploy = c + radius * np.stack([np.cos(ang), np.sin(ang)], 1)
        goal = c + radius * np.stack([np.cos(ang + turn), np.sin(ang + turn)], 1)
        half = cfg.region_half_size if cfg.scenario == "crossing" else 0.8 * cfg.region_half_size
    d = goal - deploy
    return Layout(deploy, np.full((k, 2), half), goal, np.arctan2(d[:, 1], d[:, 0]))


def obstacle_clearance_np(cfg: ScenarioConfig, pts: np.ndarray) -> np.ndarray:
    """Distance from each point (P, 2) to the nearest obstacle surface (inf without obstacles)."""
    out = np.full(len(pts), np.inf)
    for o in cfg.obstacles:
        q = pts - np.asarray(o.center)
        if o.kind == "box":
            e = np.abs(q) - np.asarray(o.size)
            d = np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(1), 0)
        elif o.kind == "sphere":
            d = np.linalg.norm(q, axis=1) - o.size[0]
        else:
            q = q.copy()
            q[:, 0] -= np.clip(q[:, 0], -o.size[0], o.size[0])
            d = np.linalg.norm(q, axis=1) - o.size[1]
        out = np.minimum(out, d)
    return out


PLACEMENT_GAP = 0.2  # metres between the discs of neighbouring placement cells


def placement_jitter(cfg: ScenarioConfig) -> float:
    """Largest per-axis jitter of a robot inside its placement cell that keeps robots apart."""
    return PLACEMENT_GAP / 2 - 0.01


def placement_slots(cfg: ScenarioConfig, layout: Layout) -> list[np.ndarray]:
    """Per community, grid cells (centres) whose jittered robots can never overlap or touch obstacles."""
    pitch = 2 * cfg.robot_radius + PLACEMENT_GAP
    out = []
    for c, h in zip(layout.deploy_centers, layout.deploy_half):
        nx = max(int(np.floor(2 * h[0] / pitch)), 1)
        ny = max(int(np.floor(2 * h[1] / pitch)), 1)
        xs = c[0] - h[0] + pitch * (np.arange(nx) + 0.5)
        ys = c[1] - h[1] + pitch * (np.arange(ny) + 0.5)
        g = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        ok = obstacle_clearance_np(cfg, g) > cfg.robot_radius + placement_jitter(cfg) * np.sqrt(2) + 0.05
        out.append(g[ok])
    return out


def desired_offsets_np(cfg: ScenarioConfig, layout: Layout) -> np.ndarray:
    """World-frame desired offset d_i* (N, 2) of each robot from its assigned community centroid."""
    from commq_mjx.features import formation_offsets_np

    return np.concatenate([
        formation_offsets_np(cfg.formation_shape, n, cfg.formation_spacing, layout.travel_heading[k])
        for k, n in enumerate(cfg.community_sizes)
    ], 0)


def static_goals(cfg: ScenarioConfig, layout: Layout) -> np.ndarray:
    """Each robot's goal (N, 2): its community's goal centre plus its formation place."""
    labels = cfg.assigned_labels
    return layout.goal_centers[labels] + desired_offsets_np(cfg, layout)
