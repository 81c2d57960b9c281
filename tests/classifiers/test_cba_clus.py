"""CBA1.CLUS (§2.3.1): exact k-d tree search, the walk, thresholds, config checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from services.classifiers.cba.clus import (
    ClusConfig,
    KdTreeSearch,
    NaiveSearch,
    cba1_clus,
)

from .cba_scenes import fig23_like, scanned


def _walk(search: KdTreeSearch | NaiveSearch, order_rng: np.random.Generator, n: int) -> list[int]:
    """Query, mark, jump — in a random mix, like the walk's branching does."""
    seq = []
    i = 0
    search.mark(i)
    for _ in range(n - 1):
        j = search.nearest(i)
        seq.append(j)
        search.mark(j)
        i = j if order_rng.random() < 0.8 else int(order_rng.integers(n))
    return seq


@pytest.mark.parametrize("seed", range(6))
def test_kdtree_search_equals_naive_search(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 400))
    xy = rng.uniform(0, 100, size=(n, 2))
    if seed % 2:
        # Duplicates and exact ties (a robot at rest sees the same spot every sample).
        xy[: n // 4] = xy[n // 4 : 2 * (n // 4)]
        xy = np.round(xy)
    kd = _walk(KdTreeSearch(xy, k=4), np.random.default_rng(seed), n)
    naive = _walk(NaiveSearch(xy), np.random.default_rng(seed), n)
    assert kd == naive


@pytest.mark.parametrize("seed", range(5))
def test_clustering_is_identical_with_either_search(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    xy = np.vstack(
        [rng.normal(c, s, size=(80, 2)) for c, s in ((0, 3), (40, 1), (80, 6))]
        + [rng.uniform(-20, 100, size=(60, 2))]
    )
    a = cba1_clus(xy, ClusConfig(), search="kdtree")
    b = cba1_clus(xy, ClusConfig(), search="naive")
    assert np.array_equal(a.labels, b.labels)
    assert np.array_equal(a.v_th_px, b.v_th_px)
    assert np.array_equal(a.c_th, b.c_th)


def test_objects_become_clusters_and_an_outlier_its_own() -> None:
    rows, owner = fig23_like()
    res = cba1_clus(rows[:, :2])
    for obj in range(4):
        labels = res.labels[owner == obj]
        if obj < 3:
            # A static wall stays together, apart from at most a split into two (Fig. 16c);
            # the moving edge (obj 3) may decompose into parallel pieces (Fig. 23b) for CCM.
            assert len(np.unique(labels)) <= 2
        # No cluster mixes two objects.
        for lab in np.unique(labels):
            assert set(owner[res.labels == lab]) == {obj}
    outlier_label = res.labels[owner == 5][0]
    assert np.sum(res.labels == outlier_label) == 1


def test_v_th_settles_near_the_intervector_spacing() -> None:
    rng = np.random.default_rng(3)
    rows = scanned((0.0, 0.0), (0.0, 60.0), (0.0, 0.0), rng, spacing_px=3.0, noise_px=0.1)
    res = cba1_clus(rows[:, :2])
    big = np.argmax(np.bincount(res.labels))
    # Started at 12 px (Fig. 17a: it starts high and falls to the typical step).
    assert res.v_th_px[big] < 4.0


def test_far_vector_starts_a_new_cluster_with_reset_thresholds() -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [100.0, 0.0]])
    res = cba1_clus(xy)
    assert res.labels.tolist() == [0, 0, 0, 1]
    assert res.v_th_px[1] == ClusConfig().v_th_init_px
    assert res.c_th[1] == ClusConfig().c_th_init


def test_empty_and_single_inputs() -> None:
    assert cba1_clus(np.zeros((0, 2))).n_clusters == 0
    one = cba1_clus(np.array([[3.0, 4.0]]))
    assert one.labels.tolist() == [0]


@pytest.mark.parametrize(
    "field,value",
    [("v_th_init_px", 0.0), ("c_th_init", -1.0), ("beta", 1.0), ("eta", -0.1),
     ("prior_std_px", 0.0), ("prior_weight", 0.0), ("neighbours", 0)],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        ClusConfig(**{field: value})


@pytest.mark.parametrize("seed", range(5))
def test_closed_form_cluster_eigen_decomposition_matches_lapack(seed: int) -> None:
    from services.classifiers.cba.stats import cluster_stats

    rng = np.random.default_rng(seed)
    xy = rng.normal(size=(9, 2)) @ rng.normal(size=(2, 2))
    st = cluster_stats(xy, np.arange(9))
    cov = np.cov(xy.T, bias=True)
    vals = np.linalg.eigvalsh(cov)[::-1]
    assert np.allclose(st.eigvals_px2, vals)
    for k in range(2):
        assert np.allclose(cov @ st.eigvecs[:, k], vals[k] * st.eigvecs[:, k])
