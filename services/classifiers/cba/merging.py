"""Compatible cluster merging (CCM) of §2.3.2, Eqs. (4)-(5).

The paper omits the algorithm ("for brevity") and gives only its criteria. This is the design
built from them.

Two kinds of decomposed cluster are merged, each by its own pairwise test:

1. **Split cluster** (end of §2.3.1, Fig. 16c): one object whose walk left and re-entered it.
   Merge clusters i and j when
   (a) their closest inter-point distance d_min satisfies d_min <= k_split * s_i and
   d_min <= k_split * s_j ("comparable with the steady state threshold obtained for each of
   the two clusters"), and
   (b) the eigenvectors of their smallest eigenvalues are nearly parallel,
   |phi_in . phi_jn| >= k1_split.
   *Choice*: s is the larger of the cluster's final v_th and the widest gap between
   successive vectors along its principal axis phi_1, floored at ``v_th_floor_px``. On the
   sonar ring a surface rescanned five times is a row of dense *tracks* (one per sensor, the
   successive echoes of one beam ~1 px apart) separated by the beam spacing (5-15 px): the
   walk's v_th settles on the ~1 px step inside a track, and the cluster itself only spans
   the beam gaps through the CVD test. The gap along phi_1 is the free space the cluster
   already bridges, so a split no wider than that is no free space at all.
2. **Parallel line-like pieces of one dynamic object** (Krishnapuram & Freg's criteria). Two
   forms occur, both "more or less parallel" (Eq. 5, |phi_in . phi_jn| >= k1, k1 close to 1):
   (i) the visible face at successive samples, as parallel lines stepping across their
   normal. These pass Eq. (4), ||v_i - v_j|| / (sqrt(lambda_i1) + sqrt(lambda_j1)) <= k3
   with k3 in [2, 4] (lambda_1 the largest eigenvalue: K&F scale the centre distance by the
   clusters' extent along their lines), and, our modification, come from mostly different
   samples: at most ``max_shared_time_fraction`` of the smaller cluster's vectors carry a
   timestamp the other also has. Two static walls facing each other across a corridor are
   parallel and pass Eq. (4) too, but both are seen in every sample.
   (ii) "the sensors detect more or less the same locations on a moving object in successive
   samples" (§2.3.2): each sensor's echoes on the moving face form a line along the motion,
   and neighbouring sensors give parallel lines side by side, all seen in the same samples.
   Our modification replaces Eq. (4) here by a same-sample adjacency: in at least half of
   the samples both clusters hold (and at least two), their vectors of that sample come
   within ``sync_link_px`` of each other, i.e. at every instant they are one connected
   surface (the same link as the §3.1 dynamic decoupling, which splits a cluster exactly
   where it is *not* connected within a sample). Corridor walls never are.
   Criterion (6) is dropped as the paper says (all vectors lie in one plane).

Only clusters with at least ``min_points`` vectors take part (a direction needs two), so a
noise cluster is never merged into an object; the caller drops those anyway.

Merging is pairwise and transitive (paper, ref. 16): every compatible pair found among the
*original* clusters is joined in a union-find forest, and each connected component becomes one
cluster. Statistics are not recomputed between merges, so the result does not depend on the
order in which pairs are examined.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.scipy_parts import kd_tree

from .stats import ClusterStats


@dataclass(frozen=True)
class CcmConfig:
    """Compatible cluster merging thresholds (§2.3.2)."""

    k_split: float = 2.5
    """Split clusters: d_min must be within k_split times each cluster's spacing s."""
    k1_split: float = 0.94
    """Split clusters: |cos| between the smallest-eigenvalue eigenvectors (0.94 ~ 20 deg)."""
    k3: float = 2.0
    """Eq. (4): centre distance over the summed major-axis std; the paper: between 2 and 4."""
    k1: float = 0.94
    """Eq. (5): |phi_in . phi_jn| >= k1, "close to 1" (0.94 ~ 20 deg; the tracks of
    neighbouring sonars fan out by the 15 deg between them)."""
    max_shared_time_fraction: float = 0.5
    """Form (i): at most this share of the smaller cluster's vectors may carry a timestamp the
    other cluster also has (our modification, see the module docstring)."""
    sync_link_px: float = 15.0
    """Form (ii): same-sample vectors of the two clusters within this distance make them one
    surface at that instant; as ClassifyConfig.decouple_link_px (the ring's beam spacing at
    ~55 px range, below the free space between objects)."""
    sync_min_fraction: float = 0.5
    """Form (ii): share of the shared samples in which the clusters must be adjacent."""
    kappa: float = 0.3
    """Form (ii) asks Eq. (5) only of two line-like clusters (sqrt(lambda_2)/sqrt(lambda_1) <=
    kappa, CBA-I_CLAS's threshold): a direction is what a line has, and it is what keeps the
    two faces at a static corner apart. A track adjacent to an area-like cluster at every
    instant is part of that object whatever its direction."""
    min_points: int = 2
    """Clusters smaller than this take no part in merging (no direction defined)."""
    v_th_floor_px: float = 2.0
    """Split clusters: a spacing below this (densely rescanned points, ~sensor noise) is
    raised to it; below the noise scale a gap says nothing about free space."""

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
        if not self.sync_link_px >= 0:
            raise ValueError(f"sync_link_px must be >= 0, got {self.sync_link_px}")
        if not 0.0 < self.sync_min_fraction <= 1.0:
            raise ValueError(f"sync_min_fraction must be in (0, 1], got {self.sync_min_fraction}")
        if not 0.0 < self.kappa < 1.0:
            raise ValueError(f"kappa must be in (0, 1), got {self.kappa}")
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


def axis_gap_px(xy: np.ndarray, stats: ClusterStats) -> float:
    """Widest gap between successive vectors of a cluster along its principal axis phi_1."""
    return _axis_gap_px(xy[stats.indices], stats)


def _axis_gap_px(pts: np.ndarray, stats: ClusterStats) -> float:
    """:func:`axis_gap_px` on the cluster's gathered rows ``pts`` = ``xy[stats.indices]``."""
    if stats.n < 2:
        return 0.0
    s = np.sort((pts - stats.center) @ stats.major_axis)
    return float((s[1:] - s[:-1]).max())


def split_compatible(
    d_min_px: float, s_i_px: float, s_j_px: float, ci: ClusterStats, cj: ClusterStats,
    config: CcmConfig,
) -> bool:
    """Split-cluster test (a) + (b) of the module docstring; s = each cluster's spacing."""
    s_i_px = max(s_i_px, config.v_th_floor_px)
    s_j_px = max(s_j_px, config.v_th_floor_px)
    if d_min_px > config.k_split * s_i_px or d_min_px > config.k_split * s_j_px:
        return False
    return abs(float(ci.minor_axis @ cj.minor_axis)) >= config.k1_split


def shared_time_fraction(t_i: np.ndarray, t_j: np.ndarray) -> float:
    """Share of the smaller cluster's vectors whose timestamp the other cluster also has."""
    return _shared_fraction(_time_counts(t_i), _time_counts(t_j))


def _time_counts(t: np.ndarray) -> dict[float, int]:
    # Equal floats are one key, as np.unique groups them (each NaN stays apart, but a NaN key
    # matches nothing either way); a cluster holds a few distinct times, so a Counter over
    # Python floats beats unique's sort.
    return dict(Counter(t.tolist()))


def _shared_fraction(a: dict[float, int], b: dict[float, int]) -> float:
    na, nb = sum(a.values()), sum(b.values())
    small, big = (a, b) if na <= nb else (b, a)
    n = min(na, nb)
    if n == 0:
        return 0.0
    return sum(c for u, c in small.items() if u in big) / n


TimeSlices = dict[float, tuple[np.ndarray, np.ndarray]]
"""Per timestamp: that sample's (xy, beam) of one cluster."""


def _by_time(xy: np.ndarray, t: np.ndarray, beams: np.ndarray) -> TimeSlices:
    order = np.argsort(t, kind="stable")
    ts = t[order]
    cuts = np.flatnonzero(np.diff(ts)) + 1
    return {
        float(ts[g[0]]): (xy[order[g]], beams[order[g]])
        for g in np.split(np.arange(ts.size), cuts)
        if g.size
    }


def sync_adjacent(a: TimeSlices, b: TimeSlices, config: CcmConfig) -> bool:
    """Form (ii)'s adjacency: in at least ``sync_min_fraction`` of the (>= 2) samples both
    clusters hold, some pair of their same-sample vectors from the same or neighbouring
    beams is within ``sync_link_px`` (the link of the §3.1 decoupling's components)."""
    shared = [u for u in a if u in b]
    if len(shared) < 2:
        return False
    need = config.sync_min_fraction * len(shared)
    link2 = config.sync_link_px**2
    hits = 0
    for k, u in enumerate(shared):
        (pa, ba), (pb, bb) = a[u], b[u]
        d = pa[:, None, :] - pb[None, :, :]
        d2 = np.einsum("ijk,ijk->ij", d, d)
        d2[np.abs(ba[:, None] - bb[None, :]) > 1] = np.inf
        if float(np.min(d2)) <= link2:
            hits += 1
            if hits >= need:
                return True
        elif hits + len(shared) - k - 1 < need:
            return False
    return False


_SYNC_WHOLE_MAX = 2048
"""Up to this many vector pairs :func:`_sync_whole` tests two clusters in one matrix; larger
pairs go sample by sample (:func:`sync_adjacent`), where the blocks are smaller."""


def _sync_whole(
    a: tuple[np.ndarray, np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray, np.ndarray],
    n_shared: int, config: CcmConfig,
) -> bool:
    """:func:`sync_adjacent`'s decision for two clusters given as (xy, t, beams), NaN-free.

    A shared sample counts there when the least squared distance over its beam-compatible
    same-sample pairs is within the link; here, when some such pair is within it: the same
    for NaN-free distances. Its early exits only stop a count whose outcome (hits >= need)
    is settled. The squared distances are the same einsum over the same differences (entries
    of the whole matrix equal those of its per-sample blocks).
    """
    if n_shared < 2:
        return False
    (pa, ta, ba), (pb, tb, bb) = a, b
    d = pa[:, None, :] - pb[None, :, :]
    d2 = np.einsum("ijk,ijk->ij", d, d)
    link = ta[:, None] == tb[None, :]
    link &= ~(np.abs(ba[:, None] - bb[None, :]) > 1)
    link &= d2 <= config.sync_link_px**2
    hits = len(set(ta[link.any(axis=1)].tolist()))
    return hits >= config.sync_min_fraction * n_shared


def merge_compatible(
    xy: np.ndarray,
    t: np.ndarray,
    clusters: Sequence[ClusterStats],
    v_th_px: Sequence[float],
    config: CcmConfig = CcmConfig(),
    beams: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Merge compatible clusters; returns the index arrays (into ``xy``) of the merged ones.

    ``clusters[k]`` and ``v_th_px[k]`` describe cluster k (v_th: its steady-state VVD
    threshold, or 0 when it has none); ``t`` is each vector's timestamp and ``beams`` its
    beam index (None: every vector counts as seen by the same beam, distance alone links).
    Clusters below ``min_points`` come back unchanged, each on its own.
    """
    if beams is None:
        beams = np.zeros(len(xy))
    k = len(clusters)
    uf = UnionFind(k)
    live = [a for a, c in enumerate(clusters) if c.n >= config.min_points]
    # Per-cluster scalars as Python floats: the pair loop is O(K^2) tiny tests, where numpy's
    # per-call overhead would dominate.
    pts: dict[int, np.ndarray] = {}
    box: dict[int, tuple[float, float, float, float]] = {}
    if live:
        # One gather for every live cluster's rows (each cluster a contiguous block, in its
        # own order) and one reduction per bound; min and max do not depend on the order.
        sizes = [clusters[a].n for a in live]
        offsets = [0, *np.cumsum(sizes).tolist()]
        gathered = xy[np.concatenate([clusters[a].indices for a in live])]
        lows = np.minimum.reduceat(gathered, offsets[:-1], axis=0).tolist()
        highs = np.maximum.reduceat(gathered, offsets[:-1], axis=0).tolist()
        for q, a in enumerate(live):
            pts[a] = gathered[offsets[q]:offsets[q + 1]]
            box[a] = (lows[q][0], lows[q][1], highs[q][0], highs[q][1])
    minor: dict[int, tuple[float, float]] = {}
    centre: dict[int, tuple[float, float]] = {}
    major_std: dict[int, float] = {}
    for a in live:
        c = clusters[a]
        (_, m0), (_, m1) = c.eigvecs.tolist()
        minor[a] = (m0, m1)
        cx, cy = c.center.tolist()
        centre[a] = (cx, cy)
        major_std[a] = math.sqrt(c.eigvals_px2.tolist()[0])
    line_like = {a: clusters[a].std_ratio <= config.kappa for a in live}
    spacing: dict[int, float] = {}
    time_counts: dict[int, dict[float, int]] = {}
    rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    by_time: dict[int, TimeSlices] = {}
    trees: dict[int, Any] = {}
    # Finite rows give no NaN distance and group times by equality, as _sync_whole needs.
    nan_free = bool(np.isfinite(xy).all()) and bool(np.isfinite(t).all())

    def own_rows(a: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if a not in rows:
            c = clusters[a]
            rows[a] = (pts[a], t[c.indices], beams[c.indices])
        return rows[a]

    def counts(a: int) -> dict[float, int]:
        if a not in time_counts:
            time_counts[a] = _time_counts(own_rows(a)[1])
        return time_counts[a]

    def sync(a: int, b: int) -> bool:
        if nan_free and clusters[a].n * clusters[b].n <= _SYNC_WHOLE_MAX:
            cb = counts(b)
            n_shared = sum(1 for u in counts(a) if u in cb)
            return _sync_whole(own_rows(a), own_rows(b), n_shared, config)
        for m in (a, b):
            if m not in by_time:
                by_time[m] = _by_time(*own_rows(m))
        return sync_adjacent(by_time[a], by_time[b], config)

    def space(a: int) -> float:
        if a not in spacing:
            spacing[a] = max(
                float(v_th_px[a]), _axis_gap_px(pts[a], clusters[a]), config.v_th_floor_px
            )
        return spacing[a]

    for ia, a in enumerate(live):
        for b in live[ia + 1:]:
            parallel = abs(minor[a][0] * minor[b][0] + minor[a][1] * minor[b][1])
            both_lines = line_like[a] and line_like[b]
            xa0, ya0, xa1, ya1 = box[a]
            xb0, yb0, xb1, yb1 = box[b]
            gap = math.hypot(max(xb0 - xa1, xa0 - xb1, 0.0), max(yb0 - ya1, ya0 - yb1, 0.0))
            if (
                (parallel >= config.k1 or not both_lines)
                and gap <= config.sync_link_px
                and sync(a, b)
            ):
                uf.union(a, b)
                continue
            if parallel < min(config.k1, config.k1_split):
                continue
            # Form (i): Eqs. (4)-(5) with the time-disjointness modification.
            spread = major_std[a] + major_std[b]
            dist = math.hypot(centre[a][0] - centre[b][0], centre[a][1] - centre[b][1])
            if (
                parallel >= config.k1
                and spread > 0.0
                and dist <= config.k3 * spread
                and _shared_fraction(counts(a), counts(b)) <= config.max_shared_time_fraction
            ):
                uf.union(a, b)
                continue
            # Split cluster: d_min against each one's spacing.
            if parallel < config.k1_split or gap > config.k_split * min(space(a), space(b)):
                continue
            small, big = (a, b) if clusters[a].n <= clusters[b].n else (b, a)
            if big not in trees:
                trees[big] = kd_tree(pts[big])
            d, _ = trees[big].query(pts[small], k=1)
            if split_compatible(float(np.min(d)), space(a), space(b), clusters[a], clusters[b],
                                config):
                uf.union(a, b)
    return [
        np.sort(clusters[group[0]].indices) if len(group) == 1
        else np.sort(np.concatenate([clusters[m].indices for m in group]))
        for group in uf.groups()
    ]
