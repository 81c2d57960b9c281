"""Shape geometry: distances, containment, ray intersections, disc overlap."""

from __future__ import annotations

import math

import numpy as np

from sim.geometry import (
    disc_overlaps_circle,
    disc_overlaps_polygon,
    point_in_polygon,
    point_segment_distance,
    polygon_edges,
    ray_circle_intersection,
    ray_segment_intersection,
    signed_distance_circle,
    signed_distance_polygon,
    unit_vectors,
)

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
# Non-convex "L" so containment is not just a convexity test.
ELL = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]])


def test_polygon_edges_close_the_loop() -> None:
    a, b = polygon_edges(SQUARE)
    assert np.array_equal(a[3], SQUARE[3]) and np.array_equal(b[3], SQUARE[0])


def test_point_segment_distance_interior_and_ends() -> None:
    d = point_segment_distance([[5.0, 3.0], [-3.0, 4.0], [13.0, -4.0]], [[0.0, 0.0]], [[10.0, 0.0]])
    assert np.allclose(d[:, 0], [3.0, 5.0, 5.0])


def test_point_in_polygon_non_convex() -> None:
    pts = np.array([[2.0, 2.0], [8.0, 2.0], [2.0, 8.0], [8.0, 8.0], [-1.0, 5.0], [11.0, 2.0]])
    assert point_in_polygon(pts, ELL).tolist() == [True, True, True, False, False, False]


def test_signed_distances() -> None:
    d = signed_distance_polygon([[5.0, 5.0], [5.0, 13.0], [13.0, 14.0]], SQUARE)
    assert np.allclose(d, [-5.0, 3.0, 5.0])
    d = signed_distance_circle([[0.0, 0.0], [6.0, 8.0]], (0.0, 0.0, 2.0))
    assert np.allclose(d, [-2.0, 8.0])




def test_ray_segment_misses_beyond_the_ends_and_parallel() -> None:
    origins = np.array([[0.0, 5.0], [0.0, 0.0]])
    dirs = unit_vectors([math.radians(45.0), 0.0])
    a, b = [[10.0, 0.0], [5.0, 0.0]], [[10.0, 10.0], [9.0, 0.0]]
    t = ray_segment_intersection(origins, dirs, a, b)
    assert math.isinf(t[0, 0])  # would meet x = 10 at y = 15, past the end
    assert math.isinf(t[1, 1])  # collinear / parallel: neighbouring edges give the echo
    assert math.isclose(t[1, 0], 10.0)


def test_ray_segment_intersection() -> None:
    origins = np.array([[0.0, 5.0], [0.0, 5.0], [0.0, 0.0]])
    dirs = unit_vectors([0.0, math.pi, math.radians(45.0)])
    t = ray_segment_intersection(origins, dirs, [[10.0, 0.0]], [[10.0, 10.0]])[:, 0]
    assert math.isclose(t[0], 10.0)
    assert math.isinf(t[1])  # pointing away
    assert math.isclose(t[2], 10.0 * math.sqrt(2.0))  # corner (10, 10)


def test_ray_circle_intersection() -> None:
    origins = np.array([[0.0, 0.0], [0.0, 0.0], [20.0, 0.0], [0.0, 2.9]])
    dirs = unit_vectors([0.0, math.pi, 0.0, 0.0])
    t = ray_circle_intersection(origins, dirs, [[20.0, 0.0, 3.0]])[:, 0]
    assert math.isclose(t[0], 17.0)
    assert math.isinf(t[1])
    assert t[2] == 0.0  # origin inside
    assert math.isclose(t[3], 20.0 - math.sqrt(9.0 - 2.9**2))


def test_disc_overlap_is_strict() -> None:
    assert disc_overlaps_polygon((15.0, 5.0), 5.5, SQUARE)
    assert not disc_overlaps_polygon((15.0, 5.0), 5.0, SQUARE)  # touching
    assert disc_overlaps_polygon((5.0, 5.0), 0.1, SQUARE)  # fully inside
    assert disc_overlaps_circle((0.0, 0.0), 1.0, (2.5, 0.0, 2.0))
    assert not disc_overlaps_circle((0.0, 0.0), 1.0, (3.5, 0.0, 2.0))
