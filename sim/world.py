"""Obstacles over time (design §6): static, constant velocity, or a waypoint path.

The state at sample t is a pure function of t, so runs are reproducible and any sample can be
evaluated without replaying the ones before it.

Choices where design §6 is silent (tested in tests/sim/test_simulation.py):

- A constant-velocity obstacle has been moving forever: its displacement is ``v * t`` for every
  integer t, so it is already dynamic at sample 0.
- A path obstacle waits at ``path[0]`` until sample 0 and sets off then, so it is static at
  sample 0 and dynamic from sample 1; after a non-looping path ends it stays at the last
  waypoint and is static again from the first sample in which it did not move.
- "Dynamic at t" means it moved by more than ``MOVE_EPS_PX`` between t-1 and t; its reported
  velocity is that displacement, px/sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.geometry import FloatArray
from sim.scenario import ObstacleSpec

__all__ = ["MOVE_EPS_PX", "ObjectState", "Scene", "World"]

MOVE_EPS_PX = 1e-9
"""Displacements at or below this (px per sample) count as not moving (float round-off)."""


@dataclass(frozen=True, eq=False)
class ObjectState:
    """Ground truth for one obstacle at one sample (design §5 ``GroundTruth.objects``)."""

    id: str
    dynamic: bool
    """Moved between the previous sample and this one."""
    velocity: tuple[float, float]
    """(vx, vy) px/sample: the displacement from the previous sample to this one."""
    polygon: np.ndarray | None
    """(K, 2) vertices, px, read-only; None for a circle."""
    circle: tuple[float, float, float] | None
    """(x, y, r) px; None for a polygon."""


@dataclass(frozen=True, eq=False)
class Scene:
    """Every obstacle boundary at one sample, flattened for vectorised sensing."""

    ids: tuple[str, ...]
    """Obstacle ids; the owner arrays below index into this."""
    edge_a: FloatArray
    """(E, 2) start points of all polygon edges."""
    edge_b: FloatArray
    """(E, 2) end points of all polygon edges."""
    edge_owner: np.ndarray
    """(E,) int, index into ``ids`` of each edge's polygon."""
    circles: FloatArray
    """(C, 3) x, y, r of all circular obstacles."""
    circle_owner: np.ndarray
    """(C,) int, index into ``ids`` of each circle."""


class _Motion:
    """Displacement of one obstacle from its file position, as a function of the sample."""

    def __init__(self, spec: ObstacleSpec) -> None:
        self._velocity = (
            np.asarray(spec.velocity, dtype=float) if spec.velocity is not None else None
        )
        self._speed = spec.speed
        self._loop = spec.loop
        if spec.path is not None:
            pts = np.asarray(spec.path, dtype=float)
            if spec.loop:
                pts = np.vstack([pts, pts[:1]])
            seg = np.hypot(*np.diff(pts, axis=0).T)
            self._path: FloatArray | None = pts
            self._arc = np.concatenate([[0.0], np.cumsum(seg)])
        else:
            self._path = None
            self._arc = np.zeros(1)

    def displacement(self, t: int) -> FloatArray:
        if self._velocity is not None:
            return self._velocity * float(t)
        if self._path is None or self._speed is None:
            return np.zeros(2)
        total = float(self._arc[-1])
        if t <= 0 or total <= 0.0:
            return np.zeros(2)
        s = self._speed * float(t)
        s = s % total if self._loop else min(s, total)
        x = np.interp(s, self._arc, self._path[:, 0])
        y = np.interp(s, self._arc, self._path[:, 1])
        return np.array([x, y]) - self._path[0]


class World:
    """The obstacles of a scenario, evaluated at any sample index."""

    def __init__(self, obstacles: Sequence[ObstacleSpec]) -> None:
        self._specs = tuple(obstacles)
        self._motions = [_Motion(o) for o in self._specs]
        self.ids: tuple[str, ...] = tuple(o.id for o in self._specs)
        a_parts, owner_parts, circles, circle_owner = [], [], [], []
        self._polygons: dict[int, FloatArray] = {}
        for i, o in enumerate(self._specs):
            if o.polygon is not None:
                poly = np.asarray(o.polygon, dtype=float)
                self._polygons[i] = poly
                a_parts.append(poly)
                owner_parts.append(np.full(len(poly), i, dtype=np.intp))
            elif o.circle is not None:
                circles.append(o.circle)
                circle_owner.append(i)
        self._edge_a = np.vstack(a_parts) if a_parts else np.zeros((0, 2))
        # Each polygon's edges run from vertex k to k+1, wrapping within that polygon.
        self._edge_b = (
            np.vstack([np.roll(p, -1, axis=0) for p in a_parts]) if a_parts else np.zeros((0, 2))
        )
        self._edge_owner = (
            np.concatenate(owner_parts) if owner_parts else np.zeros(0, dtype=np.intp)
        )
        self._circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        self._circle_owner = np.asarray(circle_owner, dtype=np.intp)

    def __len__(self) -> int:
        return len(self._specs)

    def displacements(self, t: int) -> FloatArray:
        """(M, 2) displacement of every obstacle from its file position at sample t."""
        if not self._motions:
            return np.zeros((0, 2))
        return np.vstack([m.displacement(t) for m in self._motions])

    def scene(self, t: int) -> Scene:
        """All boundaries at sample t, for the sensor and the collision check."""
        d = self.displacements(t)
        shift_e = d[self._edge_owner] if len(self._edge_owner) else np.zeros((0, 2))
        circles = self._circles.copy()
        if len(circles):
            circles[:, :2] += d[self._circle_owner]
        return Scene(
            ids=self.ids,
            edge_a=self._edge_a + shift_e,
            edge_b=self._edge_b + shift_e,
            edge_owner=self._edge_owner,
            circles=circles,
            circle_owner=self._circle_owner,
        )

    def states(self, t: int) -> tuple[ObjectState, ...]:
        """Ground truth of every obstacle at sample t, in file order."""
        now = self.displacements(t)
        before = self.displacements(t - 1)
        out = []
        for i, spec in enumerate(self._specs):
            v = now[i] - before[i]
            moved = bool(np.hypot(v[0], v[1]) > MOVE_EPS_PX)
            polygon: np.ndarray | None = None
            circle: tuple[float, float, float] | None = None
            if i in self._polygons:
                polygon = self._polygons[i] + now[i]
                polygon.setflags(write=False)
            elif spec.circle is not None:
                cx, cy, r = spec.circle
                circle = (float(cx + now[i, 0]), float(cy + now[i, 1]), float(r))
            out.append(ObjectState(
                id=spec.id,
                dynamic=moved,
                velocity=(float(v[0]), float(v[1])),
                polygon=polygon,
                circle=circle,
            ))
        return tuple(out)
