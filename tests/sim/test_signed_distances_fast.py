"""``signed_distances`` (all edges at once) gives bit for bit what one
``signed_distance_polygon`` call per polygon gives; ``polygon_edges`` is ``np.roll``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.geometry import polygon_edges, signed_distance_circle, signed_distance_polygon
from sim.scenario import load_scenario
from sim.simulation import signed_distances
from sim.world import Scene, World

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "sim" / "scenarios").rglob("*.toml"))


def _per_polygon(center: tuple[float, float], scene: Scene) -> np.ndarray:
    """The reference: one call per obstacle, as signed_distances was written before."""
    c = np.asarray(center, dtype=float).reshape(1, 2)
    out = np.full(len(scene.ids), np.inf)
    for i in np.unique(scene.edge_owner):
        out[i] = signed_distance_polygon(c, scene.edge_a[scene.edge_owner == i])[0]
    for k, i in enumerate(scene.circle_owner):
        out[i] = signed_distance_circle(c, scene.circles[k])[0]
    return out


def test_polygon_edges_is_roll() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7):
        p = rng.normal(size=(n, 2))
        a, b = polygon_edges(p)
        assert np.array_equal(a, p) and np.array_equal(b, np.roll(p, -1, axis=0))


def test_signed_distances_equal_per_polygon_on_every_scenario() -> None:
    assert SCENARIOS, "no scenarios found"
    rng = np.random.default_rng(7)
    checked = 0
    for path in SCENARIOS:
        scenario = load_scenario(path)
        world = World(scenario.obstacles)
        for t in (0, 5, 40):
            scene = world.scene(t)
            if not len(scene.ids):
                continue
            corners = scene.edge_a if len(scene.edge_a) else scene.circles[:, :2]
            lo, hi = corners.min(axis=0) - 50.0, corners.max(axis=0) + 50.0
            # Random points, the vertices themselves and points on edges' lines (ties).
            points = [*rng.uniform(lo, hi, size=(40, 2)), *corners[:10]]
            if len(scene.edge_a):
                points += [*(0.5 * (scene.edge_a[:10] + scene.edge_b[:10]))]
            for p in points:
                center = (float(p[0]), float(p[1]))
                got, want = signed_distances(center, scene), _per_polygon(center, scene)
                assert got.tobytes() == want.tobytes(), (path.name, t, center)
                checked += 1
    assert checked > 1000
