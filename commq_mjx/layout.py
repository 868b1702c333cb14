"""Host-side layout of a scenario (numpy, computed once per config): the scenarios by name
(`SCENARIOS`: each a function giving its deployment regions, goal regions and obstacles), the
placement cells robots start in, and formation places.

`formation_places` is written once for numpy and JAX (`xp`), so the static goals computed here
and the formation places the jitted step computes are the same function. A scenario whose layout
does not fit its arena is refused here, where the layout is built (`check_fits`), so the config's
schema needs no layout and every user of one (the env, `config.validate`) gets the same error.

`cfg` is a `config.ScenarioConfig`, read by its fields only: this module imports nothing of the
project. The config package stands above it: its schema takes the scenario names and obstacles
from here (through `geometry`) and its validation asks whether a layout fits.
"""

from __future__ import annotations

import dataclasses

import numpy as np

PLACEMENT_GAP = 0.2  # metres between the discs of neighbouring placement cells
PLACEMENT_JITTER = PLACEMENT_GAP / 2 - 0.01  # largest per-axis jitter that keeps robots apart


def obstacle_clearance(pos, obstacles, xp=np):
    """Distance (P,) from each point to the nearest surface of `obstacles` (`geometry.Obstacle`,
    duck-typed: this module imports nothing of the project); inf without obstacles."""
    out = xp.full(pos.shape[:1], xp.inf)
    for o in obstacles:
        out = xp.minimum(out, o.nearest(pos, xp)[1])
    return out


def _require(ok: bool, field: str, value, allowed: str) -> None:
    """The config's one-line error (`config.checks.require`), spelled here: the config package
    imports this module, not the other way round."""
    if not ok:
        raise ValueError(f"{field}={value!r} is invalid: allowed {allowed}")


@dataclasses.dataclass(frozen=True)
class Regions:
    """What a scenario declares for a config: per community k its deployment region (centre and
    half side) and its goal centre, and the obstacles it places when the config names none."""

    deploy: np.ndarray  # (K, 2) deployment region centres
    goal: np.ndarray  # (K, 2) goal centres
    half: float  # half side of every deployment region, metres
    obstacles: tuple = ()  # (kind, (x, y), size) each, the arguments of `geometry.Obstacle`


def centre_boxes(arena: float) -> tuple:
    """Four boxes around the arena centre, where the shipped scenarios' paths meet."""
    c, d, h = arena / 2, 0.12 * arena, 0.03 * arena
    return tuple(("box", (c + sx * d, c + sy * d), (h, h)) for sx in (-1, 1) for sy in (-1, 1))


# ----------------------------------------------------------------------------- the scenarios
# Each is a function of the config (read by its fields; never its obstacle_set, which asks the
# scenario) returning its Regions, registered by name in SCENARIOS.


def formation(cfg) -> Regions:
    """Parallel paths: the communities stand in a column on the west side and cross to the east,
    each keeping its row; regions shrink to keep neighbouring rows apart."""
    k, L = cfg.num_communities, cfg.arena
    ys = L * (np.arange(k) + 0.5) / k
    return Regions(deploy=np.stack([np.full(k, 0.14 * L), ys], 1), goal=np.stack([np.full(k, 0.86 * L), ys], 1),
                   half=min(cfg.region_half, L / (2 * k) - 2 * cfg.robot_radius), obstacles=centre_boxes(L))


def _ring(cfg, radius: float, turn: float, half: float) -> Regions:
    """Communities evenly spaced on a circle of `radius` around the centre, each bound for the
    point `turn` radians further round."""
    k, L = cfg.num_communities, cfg.arena
    c = np.array([L / 2, L / 2])
    ang = 2 * np.pi * np.arange(k) / k
    deploy = c + radius * np.stack([np.cos(ang), np.sin(ang)], 1)
    goal = c + radius * np.stack([np.cos(ang + turn), np.sin(ang + turn)], 1)
    return Regions(deploy, goal, half, centre_boxes(L))


def crossing(cfg) -> Regions:
    """Every path crosses the arena centre: a ring of radius 0.36 L, each community bound for the
    opposite point."""
    return _ring(cfg, 0.36 * cfg.arena, np.pi, cfg.region_half)


def dense(cfg) -> Regions:
    """A tighter ring (radius 0.28 L, regions 0.8 the size) whose paths cross pairwise off-centre:
    each community is bound for the point half a community past the opposite one."""
    return _ring(cfg, 0.28 * cfg.arena, np.pi + np.pi / max(cfg.num_communities, 2), 0.8 * cfg.region_half)


# The scenarios by name (`scenario.name`; the config's allowed names and --help choices are these
# keys): a new scenario is a function above and a line here.
SCENARIOS = {"formation": formation, "crossing": crossing, "dense": dense}


@dataclasses.dataclass(frozen=True)
class Layout:
    deploy_centers: np.ndarray  # (K, 2)
    deploy_half: np.ndarray  # (K, 2)
    goal_centers: np.ndarray  # (K, 2)
    travel_heading: np.ndarray  # (K,) direction from deployment to goal


def scenario_layout(cfg) -> Layout:
    """The regions of `cfg`'s scenario (`SCENARIOS[cfg.name]`); refused when a deployment region
    leaves the arena."""
    _require(cfg.name in SCENARIOS, "name", cfg.name, f"one of {tuple(SCENARIOS)}")
    regions = SCENARIOS[cfg.name](cfg)
    k, L, r = cfg.num_communities, cfg.arena, cfg.robot_radius
    deploy, goal, half = regions.deploy, regions.goal, np.full((k, 2), regions.half)
    for j, (c, h) in enumerate(zip(deploy, half)):
        _require(bool(np.all(c - h >= r) and np.all(c + h <= L - r)), "region_half_size", cfg.region_half,
                 f"small enough that community {j}'s deployment region lies inside the arena")
    d = goal - deploy
    return Layout(deploy, half, goal, np.arctan2(d[:, 1], d[:, 0]))


def longest_travel(cfg, layout: Layout | None = None) -> float:
    """Metres: the longest straight line from any point of a community's deployment region (its
    corners bound it) to any of that community's goal places."""
    layout = scenario_layout(cfg) if layout is None else layout
    goals = goal_places(cfg, layout)
    labels = np.repeat(np.arange(cfg.num_communities), cfg.community_sizes)
    corners = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], float)
    far = 0.0
    for k, (c, h) in enumerate(zip(layout.deploy_centers, layout.deploy_half)):
        starts = c + corners * h  # (4, 2)
        d = np.linalg.norm(starts[:, None] - goals[labels == k][None], axis=-1)
        far = max(far, float(d.max()))
    return far


def episode_limit(cfg) -> int:
    """Decisions per episode: `episode_steps` when set, else
    ceil(time_limit_factor * longest_travel / (max_speed * decision_dt))."""
    if cfg.episode_steps is not None:
        return int(cfg.episode_steps)
    return int(np.ceil(cfg.time_limit_factor * longest_travel(cfg) / (cfg.max_speed * cfg.decision_dt) - 1e-9))


def placement_cells(cfg, layout: Layout) -> list[np.ndarray]:
    """Per community, grid cells (centres) whose jittered robots can never overlap or touch obstacles."""
    pitch = 2 * cfg.robot_radius + PLACEMENT_GAP
    out = []
    for c, h in zip(layout.deploy_centers, layout.deploy_half):
        nx = max(int(np.floor(2 * h[0] / pitch)), 1)
        ny = max(int(np.floor(2 * h[1] / pitch)), 1)
        xs = c[0] - h[0] + pitch * (np.arange(nx) + 0.5)
        ys = c[1] - h[1] + pitch * (np.arange(ny) + 0.5)
        g = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        ok = obstacle_clearance(g, cfg.obstacle_set) > cfg.robot_radius + PLACEMENT_JITTER * np.sqrt(2) + 0.05
        out.append(g[ok])
    for k, n in enumerate(cfg.community_sizes):
        _require(len(out[k]) >= n, "num_robots", cfg.num_robots,
                 f"at most what the regions hold: community {k} needs {n} places, its region has "
                 f"{len(out[k])} clear of obstacles (raise region_half_size or lower robot_radius)")
    return out


def formation_places(shape: str, rank, size, spacing: float, xp=np):
    """Un-centred place (..., 2) of member `rank` of a community of `size`, in the community's
    frame (x = direction of travel)."""
    rank = xp.asarray(rank, xp.float32)
    size = xp.maximum(xp.asarray(size, xp.float32), 1.0)
    if shape == "line":
        return xp.stack([xp.zeros_like(rank), spacing * rank], -1)
    if shape == "wedge":
        side = xp.where(xp.mod(rank, 2) == 1, 1.0, -1.0)
        step = xp.floor((rank + 1) / 2)
        return xp.stack([-spacing * step, side * spacing * step], -1)
    if shape == "grid":
        cols = xp.ceil(xp.sqrt(size) - 1e-6)
        return xp.stack([-spacing * xp.floor(rank / cols), spacing * xp.mod(rank, cols)], -1)
    radius = xp.where(size > 1, spacing / (2 * xp.sin(np.pi / size)), 0.0)
    a = 2 * np.pi * rank / size
    return xp.stack([radius * xp.cos(a), radius * xp.sin(a)], -1)


def rotate(v, angle, xp=np):
    c, s = xp.cos(angle), xp.sin(angle)
    return xp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def community_offsets(cfg, k: int, heading: float) -> np.ndarray:
    """Centred formation places (n_k, 2) of community k's members by rank, turned to `heading`."""
    n = cfg.community_sizes[k]
    raw = formation_places(cfg.formation_shape, np.arange(n), n, cfg.formation_spacing)
    return rotate(raw - raw.mean(0), heading)


def goal_places(cfg, layout: Layout) -> np.ndarray:
    """The goal places (N, 2), grouped by community and in rank order within it: each community's
    goal centre plus its formation places, turned to its direction of travel."""
    goals = np.concatenate([layout.goal_centers[k] + community_offsets(cfg, k, layout.travel_heading[k])
                            for k in range(cfg.num_communities)], 0)
    r, L = cfg.robot_radius, cfg.arena
    _require(bool(np.all((goals >= r) & (goals <= L - r))), "formation_spacing", cfg.formation_spacing,
             "small enough that every robot's goal lies inside the arena")
    _require(bool(np.all(obstacle_clearance(goals, cfg.obstacle_set) > r)), "obstacles", "(layout)",
             "a layout that leaves every robot's goal clear of obstacles")
    return goals


def check_fits(cfg) -> None:
    """Raises ValueError naming the field to change when the scenario's regions, placement cells
    or goals do not fit its arena and obstacles (the builders above check as they build)."""
    lay = scenario_layout(cfg)
    placement_cells(cfg, lay)
    goal_places(cfg, lay)
