"""Compatible cluster merging (§2.3.2, Eqs. 4-5) and its union-find."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from services.classifiers.cba.merging import (
    CcmConfig,
    UnionFind,
    _by_time,
    _sync_whole,
    merge_compatible,
    sync_adjacent,
)
from services.classifiers.cba.stats import cluster_stats

from .cba_scenes import edge, scanned


def _stats(rows: np.ndarray, parts: list[np.ndarray]):  # type: ignore[no-untyped-def]
    return [cluster_stats(rows[:, :2], p) for p in parts]


def test_union_find_is_transitive() -> None:
    uf = UnionFind(5)
    assert uf.union(0, 1)
    assert uf.union(3, 1)
    assert not uf.union(0, 3)
    assert uf.groups() == [[0, 1, 3], [2], [4]]


def test_split_cluster_merges_but_a_distant_collinear_wall_does_not() -> None:
    rng = np.random.default_rng(1)
    wall = scanned((0.0, 0.0), (0.0, 40.0), (0.0, 0.0), rng)
    far = scanned((0.0, 70.0), (0.0, 100.0), (0.0, 0.0), rng)
    rows = np.vstack([wall, far])
    idx_wall = np.arange(len(wall))
    lower = idx_wall[rows[idx_wall, 1] < 20.0]
    upper = idx_wall[rows[idx_wall, 1] >= 20.0]
    idx_far = len(wall) + np.arange(len(far))
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, [lower, upper, idx_far]),
                              [3.0, 3.0, 3.0])
    assert [g.tolist() for g in groups] == [idx_wall.tolist(), idx_far.tolist()]


def test_parallel_pieces_of_a_moving_edge_merge() -> None:
    rng = np.random.default_rng(2)
    rows = scanned((50.0, 0.0), (50.0, 25.0), (-4.0, 0.0), rng)
    first = np.flatnonzero(rows[:, 2] == 0)
    rest = np.flatnonzero(rows[:, 2] > 0)
    # v_th small: the split test alone would not join them (they are 4 px apart).
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, [first, rest]), [1.0, 1.0])
    assert len(groups) == 1 and groups[0].size == len(rows)


def test_facing_walls_of_a_corridor_stay_apart() -> None:
    rng = np.random.default_rng(3)
    left = scanned((0.0, 0.0), (0.0, 100.0), (0.0, 0.0), rng)
    right = scanned((20.0, 0.0), (20.0, 100.0), (0.0, 0.0), rng)
    rows = np.vstack([left, right])
    parts = [np.arange(len(left)), len(left) + np.arange(len(right))]
    # Eqs. (4)-(5) alone hold here (parallel, centres 20 px apart, 58 px of spread); the
    # shared time stamps keep them apart.
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, parts), [3.0, 3.0])
    assert len(groups) == 2


def test_perpendicular_touching_clusters_stay_apart() -> None:
    a = edge((0.0, 0.0), (30.0, 0.0), 2.0, 0)
    b = edge((32.0, 2.0), (32.0, 30.0), 2.0, 0)
    rows = np.vstack([a, b])
    parts = [np.arange(len(a)), len(a) + np.arange(len(b))]
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, parts), [2.0, 2.0])
    assert len(groups) == 2


@pytest.mark.parametrize("field,value", [("k_split", 0.0), ("k1", 1.5), ("k3", -1.0),
                                         ("max_shared_time_fraction", 2.0), ("min_points", 1)])
def test_config_rejects_bad_values_naming_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        CcmConfig(**{field: value})


def _tracks(offsets_x: list[float], step: tuple[float, float], beams: list[int]) -> np.ndarray:
    """One sonar track per offset: the same spot of a moving face in five samples."""
    rows = []
    for x0, b in zip(offsets_x, beams, strict=True):
        for t in range(5):
            rows.append([x0 + t * step[0], 50.0 + t * step[1], float(t), float(b)])
    return np.array(rows)


def test_neighbouring_sonar_tracks_on_one_moving_face_merge() -> None:
    # Form (ii): three parallel tracks 9 px apart, all seen in every sample, from beams
    # 7, 8, 9 (a face moving away seen by three sonars). Time-disjointness fails here.
    rows = _tracks([0.0, 9.0, 18.0], (0.5, 3.0), [7, 8, 9])
    parts = [np.arange(5), 5 + np.arange(5), 10 + np.arange(5)]
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, parts), [3.0] * 3,
                              beams=rows[:, 3])
    assert len(groups) == 1


def test_same_tracks_seen_by_non_neighbouring_beams_stay_apart() -> None:
    # The same geometry from beams 3, 8, 13: three objects, not one surface.
    rows = _tracks([0.0, 9.0, 18.0], (0.5, 3.0), [3, 8, 13])
    parts = [np.arange(5), 5 + np.arange(5), 10 + np.arange(5)]
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, parts), [3.0] * 3,
                              beams=rows[:, 3])
    assert len(groups) == 3


def test_static_corner_faces_on_neighbouring_beams_stay_apart() -> None:
    # Two perpendicular static faces touching at a corner, seen together in every sample:
    # adjacency alone would make an L (a "dynamic" shape); Eq. (5) keeps the lines apart.
    a = np.vstack([edge((0.0, 0.0), (30.0, 0.0), 3.0, t, beam0=0) for t in range(5)])
    b = np.vstack([edge((31.0, 2.0), (31.0, 30.0), 3.0, t, beam0=11) for t in range(5)])
    rows = np.vstack([a, b])
    parts = [np.arange(len(a)), len(a) + np.arange(len(b))]
    groups = merge_compatible(rows[:, :2], rows[:, 2], _stats(rows, parts), [3.0, 3.0],
                              beams=rows[:, 3])
    assert len(groups) == 2


def test_split_wall_of_sonar_tracks_merges_across_a_beam_gap() -> None:
    # A static wall rescanned: dense tracks (1 px steps) 8 px apart; the walk's v_th (1 px)
    # says nothing about that gap, the gap along the wall does (see the module doc).
    rng = np.random.default_rng(4)
    rows = []
    for k, y0 in enumerate([0.0, 8.0, 16.0, 24.0, 32.0]):
        for t in range(5):
            rows.append([rng.normal(0.0, 0.2), y0 + t, float(t), float(k)])
    arr = np.array(rows)
    lower = np.flatnonzero(arr[:, 1] < 12.0)
    upper = np.flatnonzero(arr[:, 1] >= 12.0)
    # Upper piece starts one beam gap past the lower (the split of Fig. 16c).
    groups = merge_compatible(arr[:, :2], arr[:, 2], _stats(arr, [lower, upper]), [1.0, 1.0],
                              beams=arr[:, 3] * 3)
    assert len(groups) == 1


def test_the_whole_matrix_adjacency_test_agrees_with_the_per_sample_one() -> None:
    # merge_compatible answers form (ii)'s adjacency for small cluster pairs with one
    # distance matrix (_sync_whole) and for large ones sample by sample (sync_adjacent); both
    # must decide alike. Random pairs near the link distance, shared and unshared samples,
    # neighbouring and distant beams.
    rng = np.random.default_rng(5)
    cfg = CcmConfig()
    decided = set()
    for _ in range(400):
        parts = []
        for _side in range(2):
            n = int(rng.integers(1, 12))
            xy = rng.normal(0.0, 12.0, size=(n, 2))
            t = rng.integers(0, 5, size=n).astype(float)
            beams = rng.integers(0, 6, size=n).astype(float)
            parts.append((xy, t, beams))
        (xa, ta, ba), (xb, tb, bb) = parts
        n_shared = len(set(ta.tolist()) & set(tb.tolist()))
        whole = _sync_whole(parts[0], parts[1], n_shared, cfg)
        per_sample = sync_adjacent(_by_time(xa, ta, ba), _by_time(xb, tb, bb), cfg)
        assert whole == per_sample
        decided.add(whole)
    assert decided == {True, False}
