"""The range sensor: the paper's sonar ring (§2.1, Fig. 1; §3) as a true cone model.

Each sensor sits on the robot's rim at its bearing and reports the distance from itself to
the nearest obstacle point inside its wedge (full angle ``cone``, centred on the beam's
bearing). Occlusion needs no special treatment: the nearest point wins. A laser fan is the
same model with ``cone = 0`` (a single ray per beam).

Beam numbering (design §3, docs/architecture.md): on a full ring of N beams beam k looks at
``(k - (N//2 - 1)) * 360°/N`` counter-clockwise from the heading (24 sonars: 11 ahead, 12–22
left, 0–10 right, 23 behind); a partial fan spreads its beams evenly from ``-fov/2`` (beam 0)
to ``+fov/2``.

Choices where the paper is silent:

- Nearest point of a polygon edge inside a wedge: the minimum over the edge's endpoints inside
  the wedge, the foot of the perpendicular from the sensor if it is inside, and the edge's
  intersections with the wedge's two boundary rays — the distance is convex along the edge,
  so its minimum over the (one or two) pieces inside the wedge is among these.
- A sensor that is itself inside an obstacle (the robot overlaps it) reads 0 from it.
- Noise is added to the true range and floored at 0; a noisy reading above ``max_range`` is
  no echo (``inf``), so no reading ever exceeds ``max_range``. A dropout makes ``inf``.
- The random stream is the same length every scan (one normal and one uniform per beam, drawn
  whether or not the beam has an echo), so a run's randomness does not depend on the world.
"""

from __future__ import annotations

import math

import numpy as np

from sim.geometry import (
    FloatArray,
    ray_circle_intersection,
    ray_segment_intersection,
    unit_vectors,
)
from sim.scenario import SensorSpec
from sim.world import Scene

__all__ = ["RangeSensor", "beam_bearings_rad", "wedge_ranges"]

# Relative slack of the inside-wedge test so that points exactly on a boundary ray count.
_WEDGE_EPS = 1e-12


def beam_bearings_rad(count: int, fov_deg: float) -> FloatArray:
    """(count,) beam bearings, rad, counter-clockwise from the heading (design §3)."""
    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    if fov_deg >= 360.0:
        k = np.arange(count)
        return np.deg2rad((k - (count // 2 - 1)) * 360.0 / count)
    if count == 1:
        return np.zeros(1)
    return np.deg2rad(np.linspace(-fov_deg / 2.0, fov_deg / 2.0, count))


def _inside_wedge(w: FloatArray, u: FloatArray, cos_half: float) -> np.ndarray:
    """Whether vectors ``w`` (..., 2) from the apex lie within the half-angle of ``u``."""
    along = np.einsum("...i,...i->...", w, u)
    norm = np.hypot(w[..., 0], w[..., 1])
    return np.asarray(along >= norm * (cos_half - _WEDGE_EPS))


def wedge_ranges(
    origins: FloatArray, centre_rad: FloatArray, half_cone_rad: float, scene: Scene
) -> tuple[FloatArray, np.ndarray]:
    """Distance from each beam origin to the nearest obstacle point in its wedge, and its owner.

    ``origins`` (B, 2) px, ``centre_rad`` (B,) world-frame direction of each beam's centre ray.
    Returns ``(ranges (B,), owner (B,))``: ``inf`` / -1 where the wedge holds no obstacle;
    owner indexes ``scene.ids``. No range limit, no noise.
    """
    n_beams = len(origins)
    best = np.full(n_beams, np.inf)
    owner = np.full(n_beams, -1, dtype=np.intp)
    u = unit_vectors(centre_rad)
    if half_cone_rad > 0.0:
        rays_o = np.concatenate([origins, origins])
        rays_u = np.concatenate([unit_vectors(centre_rad - half_cone_rad),
                                 unit_vectors(centre_rad + half_cone_rad)])
    else:
        rays_o, rays_u = origins, u
    cos_half = math.cos(half_cone_rad)

    def take(dist_be: FloatArray, owners: np.ndarray) -> None:
        if dist_be.shape[1] == 0:
            return
        j = np.argmin(dist_be, axis=1)
        d = dist_be[np.arange(n_beams), j]
        better = d < best
        best[better] = d[better]
        owner[better] = owners[j[better]]

    if len(scene.edge_a):
        a, b = scene.edge_a, scene.edge_b
        t_ray = ray_segment_intersection(rays_o, rays_u, a, b)
        dist = t_ray if half_cone_rad <= 0.0 else np.minimum(t_ray[:n_beams], t_ray[n_beams:])
        if half_cone_rad > 0.0:
            # Edge start points are all the vertices, since every polygon is closed.
            w_vert = a[None, :, :] - origins[:, None, :]
            d_vert = np.hypot(w_vert[..., 0], w_vert[..., 1])
            ok = _inside_wedge(w_vert, u[:, None, :], cos_half)
            dist = np.minimum(dist, np.where(ok, d_vert, np.inf))
            e = b - a
            len_sq = np.einsum("ij,ij->i", e, e)
            s = np.einsum("bei,ei->be", -w_vert, e) / np.where(len_sq > 0, len_sq, 1.0)
            w_foot = w_vert + s[..., None] * e[None, :, :]
            on_edge = (s > 0.0) & (s < 1.0)
            ok = on_edge & _inside_wedge(w_foot, u[:, None, :], cos_half)
            d_foot = np.hypot(w_foot[..., 0], w_foot[..., 1])
            dist = np.minimum(dist, np.where(ok, d_foot, np.inf))
        take(dist, scene.edge_owner)
        # A sensor inside a polygon (robot overlapping it) reads 0 from it: even-odd crossings
        # of a ray towards +x, summed per polygon with a one-hot matrix.
        ox, oy = origins[:, 0:1], origins[:, 1:2]
        ax, ay, bx, by = a[None, :, 0], a[None, :, 1], b[None, :, 0], b[None, :, 1]
        straddles = (ay > oy) != (by > oy)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = ax + (oy - ay) * (bx - ax) / (by - ay)
        crossings = (straddles & (ox < x_cross)).astype(float)
        onehot = np.zeros((len(a), len(scene.ids)))
        onehot[np.arange(len(a)), scene.edge_owner] = 1.0
        inside = (crossings @ onehot).astype(np.intp) % 2 == 1
        hit = inside.any(axis=1)
        if hit.any():
            best[hit] = 0.0
            owner[hit] = np.argmax(inside[hit], axis=1)

    if len(scene.circles):
        c = scene.circles
        t_ray = ray_circle_intersection(rays_o, rays_u, c)
        dist = t_ray if half_cone_rad <= 0.0 else np.minimum(t_ray[:n_beams], t_ray[n_beams:])
        if half_cone_rad > 0.0:
            w = c[None, :, :2] - origins[:, None, :]
            ok = _inside_wedge(w, u[:, None, :], cos_half)
            d_centre = np.maximum(np.hypot(w[..., 0], w[..., 1]) - c[None, :, 2], 0.0)
            dist = np.minimum(dist, np.where(ok, d_centre, np.inf))
        take(dist, scene.circle_owner)

    return best, owner


class RangeSensor:
    """A ring or fan of range sensors on the rim of a robot of radius ``sensor_radius_px``."""

    def __init__(self, spec: SensorSpec, sensor_radius_px: float) -> None:
        if not sensor_radius_px >= 0.0:
            raise ValueError(f"sensor_radius_px: must be >= 0, got {sensor_radius_px}")
        self.spec = spec
        self.sensor_radius_px = float(sensor_radius_px)
        self.bearings_rad = beam_bearings_rad(spec.count, spec.fov_deg)
        self.bearings_rad.setflags(write=False)
        self.cone_rad = math.radians(spec.cone_deg)
        self.max_range_px = float(spec.max_range)

    def origins(self, pose: tuple[float, float, float]) -> tuple[FloatArray, FloatArray]:
        """World positions (B, 2) of the sensors and the world directions (B,) of their beams."""
        x, y, theta = pose
        world_rad = theta + self.bearings_rad
        origins = np.array([x, y]) + self.sensor_radius_px * unit_vectors(world_rad)
        return origins, world_rad

    def true_ranges(
        self, pose: tuple[float, float, float], scene: Scene
    ) -> tuple[FloatArray, np.ndarray]:
        """Noise-free ranges (B,) px (``inf`` beyond ``max_range``) and owner indices (B,)."""
        origins, world_rad = self.origins(pose)
        ranges, owner = wedge_ranges(origins, world_rad, self.cone_rad / 2.0, scene)
        far = ranges > self.max_range_px
        ranges[far] = np.inf
        owner[far] = -1
        return ranges, owner

    def measure(
        self, pose: tuple[float, float, float], scene: Scene, rng: np.random.Generator
    ) -> tuple[FloatArray, np.ndarray]:
        """Noisy ranges (B,) px and owner indices (B,), -1 where there is no echo."""
        ranges, owner = wedge_ranges(
            *self.origins(pose), self.cone_rad / 2.0, scene
        )
        n = len(ranges)
        noise = rng.normal(0.0, 1.0, size=n) * self.spec.noise_std
        lost = rng.random(size=n) < self.spec.dropout
        echo = np.isfinite(ranges)
        noisy = np.where(echo, np.maximum(ranges + np.where(echo, noise, 0.0), 0.0), np.inf)
        none = ~echo | lost | (noisy > self.max_range_px)
        noisy[none] = np.inf
        owner = owner.copy()
        owner[none] = -1
        return noisy, owner
