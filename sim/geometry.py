"""Plane geometry of the world's shapes: polygons (K, 2) and circles (x, y, r), px.

Everything broadcasts over many points / rays / edges at once, because the sensor model
evaluates every beam against every edge each sample.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "FloatArray",
    "disc_overlaps_circle",
    "disc_overlaps_polygon",
    "point_in_polygon",
    "point_segment_distance",
    "polygon_edges",
    "ray_circle_intersection",
    "ray_segment_intersection",
    "signed_distance_circle",
    "signed_distance_polygon",
    "unit_vectors",
]

# Parallelism threshold for ray/segment intersection: cross products below this (px^2 per unit
# ray length) are treated as parallel; such rays graze the edge and the neighbouring edges
# already give the echo.
_PARALLEL_EPS = 1e-12


def unit_vectors(angles_rad: ArrayLike) -> FloatArray:
    """(..., 2) unit vectors (cos a, sin a)."""
    a = np.asarray(angles_rad, dtype=float)
    return np.stack([np.cos(a), np.sin(a)], axis=-1)


def polygon_edges(polygon: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Start and end points (K, 2) of the K edges of a closed polygon given by its vertices."""
    p = np.asarray(polygon, dtype=float)
    # = np.roll(p, -1, axis=0), the same rows, without roll's generic machinery.
    return p, np.concatenate((p[1:], p[:1]))


def point_segment_distance(points: ArrayLike, a: ArrayLike, b: ArrayLike) -> FloatArray:
    """(N, E) distance from each of N points to each of E segments a[e]–b[e]."""
    p = np.asarray(points, dtype=float)[:, None, :]
    a_ = np.asarray(a, dtype=float)[None, :, :]
    ab = np.asarray(b, dtype=float)[None, :, :] - a_
    length_sq = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a_, ab) / np.where(length_sq > 0.0, length_sq, 1.0)
    t = np.clip(t, 0.0, 1.0)
    foot = a_ + t[..., None] * ab
    return np.asarray(np.hypot(*(p - foot).transpose(2, 0, 1)), dtype=float)


def point_in_polygon(points: ArrayLike, polygon: ArrayLike) -> NDArray[np.bool_]:
    """(N,) even-odd rule: whether each point lies strictly inside the polygon."""
    p = np.asarray(points, dtype=float)
    a, b = polygon_edges(polygon)
    px, py = p[:, 0:1], p[:, 1:2]
    ax, ay, bx, by = a[None, :, 0], a[None, :, 1], b[None, :, 0], b[None, :, 1]
    straddles = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
    crossings = straddles & (px < x_cross)
    return np.asarray(np.count_nonzero(crossings, axis=1) % 2 == 1)


def signed_distance_polygon(points: ArrayLike, polygon: ArrayLike) -> FloatArray:
    """(N,) distance from each point to the polygon's boundary, negative inside."""
    p = np.asarray(points, dtype=float)
    a, b = polygon_edges(polygon)
    d = point_segment_distance(p, a, b).min(axis=1)
    return np.where(point_in_polygon(p, polygon), -d, d)


def signed_distance_circle(points: ArrayLike, circle: ArrayLike) -> FloatArray:
    """(N,) distance from each point to the circle (x, y, r), negative inside."""
    p = np.asarray(points, dtype=float)
    cx, cy, r = np.asarray(circle, dtype=float)
    return np.asarray(np.hypot(p[:, 0] - cx, p[:, 1] - cy) - r, dtype=float)


def disc_overlaps_polygon(center: ArrayLike, radius: float, polygon: ArrayLike) -> bool:
    """Whether a disc and a polygon share interior points (touching is not overlapping)."""
    c = np.asarray(center, dtype=float).reshape(1, 2)
    return bool(signed_distance_polygon(c, polygon)[0] < radius)


def disc_overlaps_circle(center: ArrayLike, radius: float, circle: ArrayLike) -> bool:
    """Whether a disc and a circular obstacle share interior points."""
    c = np.asarray(center, dtype=float).reshape(1, 2)
    return bool(signed_distance_circle(c, circle)[0] < radius)


def ray_segment_intersection(
    origins: ArrayLike, directions: ArrayLike, a: ArrayLike, b: ArrayLike
) -> FloatArray:
    """(R, E) distance along each of R rays (unit ``directions``) to each segment a–b.

    ``inf`` where the ray misses the segment (or runs parallel to it). Solves
    ``o + t u = a + s (b - a)`` for t >= 0, 0 <= s <= 1 by 2-D cross products.
    """
    o = np.asarray(origins, dtype=float)[:, None, :]
    u = np.asarray(directions, dtype=float)[:, None, :]
    a_ = np.asarray(a, dtype=float)[None, :, :]
    e = np.asarray(b, dtype=float)[None, :, :] - a_
    w = a_ - o
    denom = u[..., 0] * e[..., 1] - u[..., 1] * e[..., 0]
    parallel = np.abs(denom) <= _PARALLEL_EPS * np.hypot(e[..., 0], e[..., 1])
    safe = np.where(parallel, 1.0, denom)
    t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / safe
    s = (w[..., 0] * u[..., 1] - w[..., 1] * u[..., 0]) / safe
    hit = ~parallel & (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
    return np.where(hit, t, np.inf)


def ray_circle_intersection(
    origins: ArrayLike, directions: ArrayLike, circles: ArrayLike
) -> FloatArray:
    """(R, C) distance along each ray (unit ``directions``) to the first point of each disc.

    0 when the origin is inside the disc, ``inf`` when the ray misses it. ``circles`` is (C, 3).
    """
    o = np.asarray(origins, dtype=float)[:, None, :]
    u = np.asarray(directions, dtype=float)[:, None, :]
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    centre = c[None, :, :2]
    r = c[None, :, 2]
    w = centre - o
    along = np.einsum("...i,...i->...", w, u)
    dist_sq = np.einsum("...i,...i->...", w, w)
    disc = along**2 - (dist_sq - r**2)
    inside = dist_sq <= r**2
    t_near = along - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (t_near >= 0.0)
    return np.where(inside, 0.0, np.where(hit, t_near, np.inf))
