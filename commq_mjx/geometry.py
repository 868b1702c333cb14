"""Static obstacles and walls: every question about an obstacle's shape is answered here.

One class per obstacle kind (box, sphere, capsule) says how many size numbers it takes, the
vector from a point to its nearest surface point with the signed distance (for host-side numpy
and for jitted JAX alike: `xp` is `numpy` or `jax.numpy`), its MJCF geom and its outline for
figures. The arena's four walls are half-planes with the same answers. Nothing else in the
project switches on an obstacle's kind. The obstacles a scenario places by default are its
layout's (`layout.SCENARIOS`), built here into `Obstacle`s.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from commq_mjx.layout import SCENARIOS


def _norm(xp, v):
    return xp.sqrt(xp.sum(v * v, axis=-1) + 1e-24)


class _Box:
    size_names = ("half_x", "half_y")

    @staticmethod
    def nearest(center, size, pos, xp):
        c, h = xp.asarray(center), xp.asarray(size)
        q = pos - c
        outside_vec = xp.clip(q, -h, h) - q
        depth = h - xp.abs(q)  # (P, 2), both positive inside
        inside = xp.all(depth >= 0, axis=-1)
        axis_x = depth[:, 0] <= depth[:, 1]  # the nearer face is a vertical (x) face
        sx, sy = xp.where(q[:, 0] >= 0, 1.0, -1.0), xp.where(q[:, 1] >= 0, 1.0, -1.0)
        zero = xp.zeros_like(q[:, 0])
        inside_vec = xp.where(axis_x[:, None], xp.stack([sx * depth[:, 0], zero], -1),
                              xp.stack([zero, sy * depth[:, 1]], -1))
        vec = xp.where(inside[:, None], inside_vec, outside_vec)
        d = xp.where(inside, -xp.min(depth, axis=-1), _norm(xp, outside_vec))
        return vec, d

    @staticmethod
    def mjcf(center, size, z, height):
        return f'type="box" pos="{center[0]} {center[1]} {z}" size="{size[0]} {size[1]} {height}"'

    @staticmethod
    def outline(center, size, points=32):
        (x, y), (hx, hy) = center, size
        return np.asarray([[x - hx, y - hy], [x + hx, y - hy], [x + hx, y + hy], [x - hx, y + hy]])


def _round_nearest(core, radius, pos, xp):
    """Nearest surface point of a disc of `radius` around the point `core` (P, 2) nearest to pos."""
    to_c = core - pos
    dc = _norm(xp, to_c)
    vec = to_c * (1.0 - radius / xp.maximum(dc, 1e-6))[:, None]
    return vec, dc - radius


class _Sphere:
    size_names = ("radius",)

    @staticmethod
    def nearest(center, size, pos, xp):
        core = xp.broadcast_to(xp.asarray(center), pos.shape)
        return _round_nearest(core, size[0], pos, xp)

    @staticmethod
    def mjcf(center, size, z, height):
        return f'type="sphere" pos="{center[0]} {center[1]} {z}" size="{size[0]}"'

    @staticmethod
    def outline(center, size, points=32):
        a = np.linspace(0, 2 * np.pi, points, endpoint=False)
        return np.asarray(center) + size[0] * np.stack([np.cos(a), np.sin(a)], -1)


class _Capsule:
    """A horizontal stadium: the segment from center - (hx, 0) to center + (hx, 0), inflated by radius."""

    size_names = ("half_length", "radius")

    @staticmethod
    def nearest(center, size, pos, xp):
        hx, radius = size
        core = xp.stack([xp.clip(pos[:, 0], center[0] - hx, center[0] + hx),
                         xp.full_like(pos[:, 1], center[1])], -1)
        return _round_nearest(core, radius, pos, xp)

    @staticmethod
    def mjcf(center, size, z, height):
        (x, y), (hx, r) = center, size
        return f'type="capsule" fromto="{x - hx} {y} {z} {x + hx} {y} {z}" size="{r}"'

    @staticmethod
    def outline(center, size, points=32):
        (x, y), (hx, r) = center, size
        a = np.linspace(-np.pi / 2, np.pi / 2, points // 2)
        right = np.stack([x + hx + r * np.cos(a), y + r * np.sin(a)], -1)
        left = np.stack([x - hx - r * np.cos(a), y - r * np.sin(a)], -1)
        return np.concatenate([right, left])


SHAPES: dict[str, Any] = {"box": _Box, "sphere": _Sphere, "capsule": _Capsule}
OBSTACLE_KINDS = tuple(SHAPES)


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A static obstacle in the plane: `kind` one of OBSTACLE_KINDS, `center` (x, y) in metres,
    `size` the kind's numbers: box (half_x, half_y), sphere (radius,), capsule (half_length, radius)."""

    kind: str
    center: tuple[float, float]
    size: tuple[float, ...]

    def __post_init__(self):
        if self.kind not in SHAPES:
            raise ValueError(f"obstacle.kind={self.kind!r} is invalid: allowed one of {OBSTACLE_KINDS}")
        if len(self.center) != 2:
            raise ValueError(f"obstacle.center={self.center!r} is invalid: allowed a pair (x, y)")
        names = SHAPES[self.kind].size_names
        if len(self.size) != len(names) or not all(float(s) > 0 for s in self.size):
            raise ValueError(f"obstacle.size={self.size!r} is invalid: allowed {len(names)} positive "
                             f"number(s) {names} for a {self.kind}")
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "size", tuple(float(s) for s in self.size))

    def nearest(self, pos, xp=np):
        """Vector (P, 2) from each point to the nearest surface point, and the signed distance
        (P,) to the surface (negative inside)."""
        return SHAPES[self.kind].nearest(self.center, self.size, pos, xp)

    def mjcf(self, z: float, height: float) -> str:
        return SHAPES[self.kind].mjcf(self.center, self.size, z, height)

    def outline(self, points: int = 32) -> np.ndarray:
        """Polygon (P, 2) of the obstacle's boundary, for figures."""
        return SHAPES[self.kind].outline(self.center, self.size, points)


def default_obstacles(scenario) -> tuple[Obstacle, ...]:
    """The obstacles of `scenario` (a `config.ScenarioConfig`) when it names none: those its
    layout function places (four boxes around the centre for the shipped scenarios)."""
    return tuple(Obstacle(kind, center, size) for kind, center, size in SCENARIOS[scenario.name](scenario).obstacles)


def scenario_names() -> tuple[str, ...]:
    """The registered scenarios (`layout.SCENARIOS`), for the config's schema, which imports no
    layout itself."""
    return tuple(SCENARIOS)


NUM_WALLS = 4


def surfaces(pos, obstacles, arena_size: float, xp=np):
    """For each point (P, 2): the vector to the nearest point of each wall (4: west, east, south,
    north) then each obstacle, (P, 4 + M, 2), and the signed centre-to-surface distance (P, 4 + M)."""
    x, y = pos[:, 0], pos[:, 1]
    zero = xp.zeros_like(x)
    vecs = [xp.stack([-x, zero], -1), xp.stack([arena_size - x, zero], -1),
            xp.stack([zero, -y], -1), xp.stack([zero, arena_size - y], -1)]
    dists = [x, arena_size - x, y, arena_size - y]
    for o in obstacles:
        v, d = o.nearest(pos, xp)
        vecs.append(v)
        dists.append(d)
    return xp.stack(vecs, 1), xp.stack(dists, -1)

