"""Gustafson-Kessel (§2.4) and the §2.4 reassignment (Fig. 26)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.special import comb

from services.classifiers.cba.gk import GkConfig, gustafson_kessel
from services.classifiers.cba.reassign import ReassignConfig, reassign


def adjusted_rand_index(a: np.ndarray, b: np.ndarray) -> float:
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(table, (ai, bi), 1)
    sum_ij = comb(table, 2).sum()
    sum_a = comb(table.sum(axis=1), 2).sum()
    sum_b = comb(table.sum(axis=0), 2).sum()
    expected = sum_a * sum_b / comb(len(a), 2)
    return float((sum_ij - expected) / (0.5 * (sum_a + sum_b) - expected))


def _ellipses(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    specs = [((0.0, 0.0), 0.0), ((60.0, 10.0), np.pi / 3), ((20.0, 60.0), -np.pi / 4),
             ((80.0, 70.0), np.pi / 2)]
    xy, truth = [], []
    for k, (c, ang) in enumerate(specs):
        pts = rng.normal(0.0, 1.0, size=(120, 2)) * np.array([12.0, 1.2])
        rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        xy.append(pts @ rot.T + np.asarray(c))
        truth.append(np.full(120, k))
    return np.vstack(xy), np.concatenate(truth)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gk_recovers_elliptical_clusters_of_different_orientation(seed: int) -> None:
    xy, truth = _ellipses(np.random.default_rng(seed))
    res = gustafson_kessel(xy, GkConfig(n_clusters=4, seed=seed))
    assert adjusted_rand_index(res.labels, truth) > 0.9
    assert np.allclose(res.memberships.sum(axis=0), 1.0)
    # Each recovered cluster's norm is elongated like its ellipse (std ratio 0.1).
    vals = np.linalg.eigvalsh(res.covariances)
    assert np.all(np.sqrt(vals[:, 0] / vals[:, 1]) < 0.25)


def test_gk_is_deterministic_and_respects_the_iteration_cap() -> None:
    xy, _ = _ellipses(np.random.default_rng(5))
    a = gustafson_kessel(xy)
    b = gustafson_kessel(xy)
    assert np.array_equal(a.memberships, b.memberships)
    capped = gustafson_kessel(xy, GkConfig(max_iter=2, tol=1e-12))
    assert capped.iterations == 2 and not capped.converged


def test_gk_survives_exactly_collinear_and_duplicate_points() -> None:
    xy = np.column_stack([np.repeat(np.arange(10.0), 3), np.zeros(30)])
    res = gustafson_kessel(xy)
    assert np.all(np.isfinite(res.memberships))
    assert res.memberships.shape == (8, 30)
    few = gustafson_kessel(np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]]))
    assert few.memberships.shape[0] == 2  # no more clusters than distinct points


def test_reassignment_fixes_a_planted_misassigned_vector() -> None:
    rng = np.random.default_rng(26)
    a = rng.normal(0.0, 1.0, size=(60, 2)) * [8.0, 1.0]
    b = rng.normal(0.0, 1.0, size=(60, 2)) * [1.0, 8.0] + [30.0, 0.0]
    xy = np.vstack([a, b])
    truth = np.repeat([0, 1], 60)
    labels = truth.copy()
    planted = 60 + int(np.argmin(np.abs(b[:, 1])))  # a vector in the middle of b
    labels[planted] = 0
    fixed = reassign(xy, labels)
    assert np.array_equal(fixed, truth)


def test_reassignment_leaves_a_correct_partition_alone() -> None:
    rng = np.random.default_rng(4)
    xy = np.vstack([rng.normal(0, 1, (40, 2)), rng.normal(0, 1, (40, 2)) + [20.0, 0.0]])
    truth = np.repeat([0, 1], 40)
    assert np.array_equal(reassign(xy, truth), truth)


@pytest.mark.parametrize("field,value", [("n_clusters", 0), ("fuzzifier", 1.0), ("rho", 0.0),
                                         ("tol", 0.0), ("max_iter", 0), ("gamma", 2.0),
                                         ("max_condition", 0.5)])
def test_gk_config_rejects_bad_values_naming_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        GkConfig(**{field: value})


def test_reassign_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="max_passes"):
        ReassignConfig(max_passes=0)
