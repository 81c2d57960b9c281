"""Synthetic point windows for the CBA tests: rows [x, y, t, beam], five samples."""

from __future__ import annotations

import numpy as np


def edge(
    p0: tuple[float, float], p1: tuple[float, float], spacing_px: float, t: int,
    beam0: int = 0,
) -> np.ndarray:
    """Points every ``spacing_px`` along the segment p0-p1, stamped ``t``."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(np.linalg.norm(b - a) // spacing_px) + 1, 2)
    s = np.linspace(0.0, 1.0, n)[:, None]
    xy = a + s * (b - a)
    return np.column_stack([xy, np.full(n, float(t)), beam0 + np.arange(n)])


def scanned(
    p0: tuple[float, float], p1: tuple[float, float], velocity: tuple[float, float],
    rng: np.random.Generator, spacing_px: float = 3.0, noise_px: float = 0.3,
    samples: int = 5,
) -> np.ndarray:
    """An edge scanned in ``samples`` samples while it moves by ``velocity`` px/sample; each
    sample's echoes are offset along the edge (the beams hit other places) and noisy."""
    rows = []
    v = np.asarray(velocity, float)
    d = np.asarray(p1, float) - np.asarray(p0, float)
    u = d / np.linalg.norm(d)
    for t in range(samples):
        shift = rng.uniform(0, spacing_px) * u
        a = np.asarray(p0, float) + t * v + shift * 0.5
        b = np.asarray(p1, float) + t * v - shift * 0.5
        e = edge(tuple(a), tuple(b), spacing_px, t)
        e[:, :2] += rng.normal(0.0, noise_px, size=(len(e), 2))
        rows.append(e)
    return np.vstack(rows)


def fig23_like(seed: int = 23) -> tuple[np.ndarray, np.ndarray]:
    """Three static walls, an edge moving across itself, an edge sliding along itself and one
    outlier (paper Fig. 23a). Returns the window and each row's object id (5 = outlier)."""
    rng = np.random.default_rng(seed)
    parts = [
        scanned((155.0, 55.0), (155.0, 97.0), (0.0, 0.0), rng),  # 0: static 1, left wall
        scanned((215.0, 175.0), (250.0, 175.0), (0.0, 0.0), rng),  # 1: static 3, far wall
        scanned((232.0, 50.0), (232.0, 93.0), (0.0, 0.0), rng),  # 2: static 5, right wall
        scanned((262.0, 100.0), (262.0, 125.0), (-4.0, 0.0), rng),  # 3: dynamic 4, across
    ]
    outlier = np.array([[241.0, 70.0, 4.0, 99.0]])
    rows = np.vstack([*parts, outlier])
    owner = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)] + [np.array([5])])
    return rows, owner
