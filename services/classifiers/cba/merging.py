"""Compatible cluster merging (CCM) of §2.3.2, Eqs. (4)-(5).

The paper omits the algorithm ("for brevity") and gives only its criteria. This is the design
built from them.

Two kinds of decomposed cluster are merged, each by its own pairwise test:

1. **Split cluster** (end of §2.3.1, Fig. 16c): one object whose walk left and re-entered it.
   Merge clusters i and j when
   (a) their closest inter-point distance d_min satisfies d_min <= k_split * v_i and
   d_min <= k_split * v_j, v being each cluster's steady-state v_th (floored at
   ``v_th_floor_px``, the sensor-noise scale) ("comparable with the
   steady state threshold obtained for each of the two clusters"), and
   (b) the eigenvectors of their smallest eigenvalues are nearly parallel,
   |phi_in . phi_jn| >= k1_split.
2. **Parallel line-like pieces of one dynamic object** (Krishnapuram & Freg's criteria):
   (4) ||v_i - v_j|| / (sqrt(lambda_i1) + sqrt(lambda_j1)) <= k3 with k3 in [2, 4], where
   lambda_1 is the largest eigenvalue (K&F scale the centre distance by the clusters' extent
   along their lines), and (5) |phi_in . phi_jn| >= k1 with k1 close to 1. Criterion (6) is
   dropped as the paper says (all vectors lie in one plane).
   *Modification* (the paper says "with certain modifications" without naming them): the two
   pieces must come from mostly different samples. A moving edge is seen at successive
   positions in successive samples, so its pieces split along time; two static walls facing
   each other across a corridor are parallel and satisfy (4) but are both seen in every sample.
   The fraction of the smaller cluster's vectors whose timestamp also occurs in the other
   cluster must be at most ``max_shared_time_fraction``.

Only clusters with at least ``min_points`` vectors take part (a direction needs two), so a
noise cluster is never merged into an object; the caller drops those anyway.

Merging is pairwise and transitive (paper, ref. 16): every compatible pair found among the
*original* clusters is joined in a union-find forest, and each connected component becomes one
cluster. Statistics are not recomputed between merges, so the result does not depend on the
order in which pairs are examined.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .stats import ClusterStats


@dataclass(frozen=True)
class CcmConfig:
    """Compatible cluster merging thresholds (§2.3.2)."""

    k_split: float = 2.0
    """Split clusters: d_min must be within k_split times each cluster's steady-state v_th."""
    k1_split: float = 0.94
    """Split clusters: |cos| between the smallest-eigenvalue eigenvectors (0.94 ~ 20 deg)."""
    k3: float = 2.0
    """Eq. (4): centre distance over the summed major-axis std; the paper: between 2 and 4."""
    k1: float = 0.94
    """Eq. (5): |phi_in . phi_jn| >= k1, "close to 1" (0.94 ~ 20 deg)."""
    max_shared_time_fraction: float = 0.5
    """Eqs. (4)-(5) pairs: at most this share of the smaller cluster's vectors may carry a
    timestamp the other cluster also has (our modification, see the module docstring)."""
    min_points: int = 2
    """Clusters smaller than this take no part in merging (no direction defined)."""
    v_th_floor_px: float = 2.0
    """Split clusters: a steady-state v_th below this (densely rescanned points, ~sensor
    noise) is raised to it; below the noise scale v_th says nothing about free space."""

    def __post_init__(self) -> None:
        if not self.k_split > 0:
            raise ValueError(f"k_split must be > 0, got {self.k_split}")
        if not 0.0 <= self.k1_split <= 1.0:
            raise ValueError(f"k1_split must be in [0, 1], got {self.k1_split}")
        if not self.k3 > 0:
            raise ValueError(f"k3 must be > 0, got {self.k3}")
        if not 0.0 <= self.k1 <= 1.0:
            raise ValueError(f"k1 must be in [0, 1], got {self.k1}")
        if not 0.0 <= self.max_shared_time_fraction <= 1.0:
            raise ValueError(
                f"max_shared_time_fraction must be in [0, 1], got {self.max_shared_time_fraction}"
            )
        if not self.v_th_floor_px >= 0:
            raise ValueError(f"v_th_floor_px must be >= 0, got {self.v_th_floor_px}")
        if self.min_points < 2:
            raise ValueError(f"min_points must be >= 2, got {self.min_points}")


class UnionFind:
    """Disjoint sets over 0..n-1 with path halving and union by size."""

    def __init__(self, n: int) -> None:
        self._parent = list(range(n))
        self._size = [1] * n

    def find(self, a: int) -> int:
        parent = self._parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(self, a: int, b: int) -> bool:
        """Join the sets of ``a`` and ``b``; False if they were already one."""
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        if self._size[ra] < self._size[rb]:
            ra, rb = rb, ra
        self._parent[rb] = ra
        self._size[ra] += self._size[rb]
        return True

    def groups(self) -> list[list[int]]:
        """The sets, each sorted, ordered by their smallest member."""
        out: dict[int, list[int]] = {}
        for a in range(len(self._parent)):
            out.setdefault(self.find(a), []).append(a)
        return sorted(out.values(), key=lambda g: g[0])


def split_compatible(
    d_min_px: float, v_i_px: float, v_j_px: float, ci: ClusterStats, cj: ClusterStats,
    config: CcmConfig,
) -> bool:
    """Split-cluster test (a) + (b) of the module docstring."""
    v_i_px = max(v_i_px, config.v_th_floor_px)
    v_j_px = max(v_j_px, config.v_th_floor_px)
    if d_min_px > config.k_split * v_i_px or d_min_px > config.k_split * v_j_px:
        return False
    return abs(float(ci.minor_axis @ cj.minor_axis)) >= config.k1_split


def krishnapuram_compatible(
    ci: ClusterStats, cj: ClusterStats, shared_time_fraction: float, config: CcmConfig
) -> bool:
    """Eqs. (4) and (5) plus the time-disjointness modification."""
    if shared_time_fraction > config.max_shared_time_fraction:
        return False
    spread = np.sqrt(ci.eigvals_px2[0]) + np.sqrt(cj.eigvals_px2[0])
    dist = float(np.linalg.norm(ci.center - cj.center))
    if spread <= 0.0 or dist / spread > config.k3:
        return False
    return abs(float(ci.minor_axis @ cj.minor_axis)) >= config.k1


def shared_time_fraction(t_i: np.ndarray, t_j: np.ndarray) -> float:
    """Share of the smaller cluster's vectors whose timestamp the other cluster also has."""
    small, big = (t_i, t_j) if t_i.size <= t_j.size else (t_j, t_i)
    if small.size == 0:
        return 0.0
    return float(np.isin(small, np.unique(big)).mean())


def merge_compatible(
    xy: np.ndarray,
    t: np.ndarray,
    clusters: Sequence[ClusterStats],
    v_th_px: Sequence[float],
    config: CcmConfig = CcmConfig(),
) -> list[np.ndarray]:
    """Merge compatible clusters; returns the index arrays (into ``xy``) of the merged ones.

    ``clusters[k]`` and ``v_th_px[k]`` describe cluster k; ``t`` is each vector's timestamp.
    Clusters below ``min_points`` come back unchanged, each on its own.
    """
    k = len(clusters)
    uf = UnionFind(k)
    eligible = [c.n >= config.min_points for c in clusters]
    trees = [cKDTree(xy[c.indices]) if eligible[a] else None for a, c in enumerate(clusters)]
    lo = [xy[c.indices].min(axis=0) for c in clusters]
    hi = [xy[c.indices].max(axis=0) for c in clusters]
    times = [t[c.indices] for c in clusters]
    for a in range(k):
        if not eligible[a]:
            continue
        for b in range(a + 1, k):
            if not eligible[b]:
                continue
            ca, cb = clusters[a], clusters[b]
            if krishnapuram_compatible(
                ca, cb, shared_time_fraction(times[a], times[b]), config
            ):
                uf.union(a, b)
                continue
            reach = config.k_split * max(min(v_th_px[a], v_th_px[b]), config.v_th_floor_px)
            gap = np.maximum(lo[b] - hi[a], lo[a] - hi[b]).clip(min=0.0)
            if float(np.hypot(*gap)) > reach:
                continue
            small, big = (a, b) if ca.n <= cb.n else (b, a)
            tree = trees[big]
            assert tree is not None
            d, _ = tree.query(xy[clusters[small].indices], k=1)
            if split_compatible(float(np.min(d)), v_th_px[a], v_th_px[b], ca, cb, config):
                uf.union(a, b)
    return [
        np.sort(np.concatenate([clusters[m].indices for m in group])) for group in uf.groups()
    ]
