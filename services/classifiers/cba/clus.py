"""CBA1.CLUS, the self-organising one-pass clustering of CBA-I (paper §2.3.1, Figs. 16-17).

The walk starts at the first feature vector (the procedure says "arbitrary"; we take row 0 so
the result is reproducible — the map builder orders rows oldest sample first, then by beam)
and always steps to the nearest *unconsidered* vector (VVD, Euclidean). A step within the
current cluster's adaptive threshold v_th joins that cluster (step 3) and adapts v_th with the
forgetting factor and c_th with the boundary parameter eta; a longer step is offered to the
Mahalanobis-nearest centre (CVD, step 4) and founds a new cluster if that fails c_th.

Thresholds are kept per cluster: Fig. 17 plots "v_th for a cluster", step 4d(iv) resets them
for each new cluster, and compatible cluster merging (§2.3.2) needs "the steady state threshold
v_th obtained for each of the two clusters". The walk uses the thresholds of the cluster that
owns the current vector; step 4c tests the candidate cluster's own c_th.

The paper gives no values for the initial thresholds, beta or eta. The defaults below were
chosen on the paper's own scale (sonar ring, walls scanned over five samples, sensor noise
~0.5 px) and are checked by the tests in ``tests/classifiers/test_cba_clus.py``.

The nearest-unconsidered search (:class:`KdTreeSearch`) answers from a precomputed k-nearest
list of every vector and only falls back to a tree over the still-unconsidered vectors when the
whole list is used up (at a cluster's end), so the pass costs ~N log N. :class:`NaiveSearch` is
the O(N^2) reference it must agree with exactly: ties in distance go to the lowest index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class ClusConfig:
    """Parameters of CBA1.CLUS (§2.3.1); the paper names them but gives no values."""

    v_th_init_px: float = 12.0
    """Starting VVD threshold v_th (px); "generally of a higher value" than its steady state.
    Above the sonar ring's beam-to-beam spacing on a near object (~10 px at 40 px range) and
    below the free space that separates objects."""
    c_th_init: float = 3.0
    """Starting CVD threshold c_th (Mahalanobis units): three standard deviations."""
    beta: float = 0.3
    """Forgetting factor beta in v_th <- (1 - beta) v_th + beta * vvd (alpha = 1 - beta)."""
    eta: float = 0.5
    """Boundary parameter eta of step 3f: c_th tracks the largest in-cluster CVD plus eta."""
    prior_std_px: float = 2.0
    """Isotropic prior std s0 of the regularised covariance (see stats.regularised_covariance);
    a few times the sensor noise, so a one-vector cluster is a disc of ~s0 * c_th."""
    prior_weight: float = 2.0
    """Pseudo-vector count w of that prior; its pull fades as 1/n."""
    neighbours: int = 12
    """Length of the precomputed nearest-neighbour list per vector (search speed only)."""

    def __post_init__(self) -> None:
        if not self.v_th_init_px > 0:
            raise ValueError(f"v_th_init_px must be > 0, got {self.v_th_init_px}")
        if not self.c_th_init > 0:
            raise ValueError(f"c_th_init must be > 0, got {self.c_th_init}")
        if not 0.0 < self.beta < 1.0:
            raise ValueError(f"beta must be in (0, 1), got {self.beta}")
        if not self.eta >= 0:
            raise ValueError(f"eta must be >= 0, got {self.eta}")
        if not self.prior_std_px > 0:
            raise ValueError(f"prior_std_px must be > 0, got {self.prior_std_px}")
        if not self.prior_weight > 0:
            raise ValueError(f"prior_weight must be > 0, got {self.prior_weight}")
        if self.neighbours < 1:
            raise ValueError(f"neighbours must be >= 1, got {self.neighbours}")


@dataclass(frozen=True)
class ClusResult:
    """Output of CBA1.CLUS: a label per vector and each cluster's final thresholds."""

    labels: np.ndarray
    """(N,) cluster index 0..K-1 of every vector, in order of cluster creation."""
    v_th_px: np.ndarray
    """(K,) each cluster's v_th when the walk left it for the last time (its steady state)."""
    c_th: np.ndarray
    """(K,) each cluster's final c_th."""

    @property
    def n_clusters(self) -> int:
        return int(self.v_th_px.size)


class NearestUnconsidered(Protocol):
    """Step 2's search: the nearest vector not yet tagged as considered."""

    def mark(self, i: int) -> None:
        """Tag vector ``i`` as considered."""

    def nearest(self, i: int) -> int:
        """Index of the nearest unconsidered vector to vector ``i`` (lowest index on ties)."""


class NaiveSearch:
    """O(N) per query reference: distances to every vector, considered ones masked out."""

    def __init__(self, xy: np.ndarray) -> None:
        self._xy = xy
        self._considered = np.zeros(len(xy), dtype=bool)

    def mark(self, i: int) -> None:
        self._considered[i] = True

    def nearest(self, i: int) -> int:
        d = self._xy - self._xy[i]
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        dist[self._considered] = np.inf
        return int(np.argmin(dist))


class KdTreeSearch:
    """Nearest-unconsidered search over a k-d tree, exact and ~log N per query on average.

    Each vector's ``k`` nearest neighbours are found once in one batched query. A query walks
    that sorted list to its first unconsidered entry; only if every entry is considered (or a
    distance tie may continue past the list) does it ask a second tree that holds just the
    vectors unconsidered when it was built. That tree is rebuilt once more than half of its
    vectors have been considered since, so the rebuilds cost O(N log N) in total.
    """

    def __init__(self, xy: np.ndarray, k: int = 12) -> None:
        self._xy = xy
        n = len(xy)
        self._n = n
        self._considered = np.zeros(n, dtype=bool)
        # The walk asks one query per vector: plain Python lists beat numpy's per-call
        # overhead on rows of a dozen entries.
        self._flag: list[bool] = [False] * n
        self._remaining = n
        tree = cKDTree(xy)
        kk = min(k + 1, n)
        d, idx = tree.query(xy, k=kk)
        self._nd: list[list[float]] = np.asarray(d).reshape(n, kk).tolist()
        self._ni: list[list[int]] = np.asarray(idx).reshape(n, kk).tolist()
        self._full = kk == n
        self._sub_tree = tree
        self._sub_idx = np.arange(n)

    def mark(self, i: int) -> None:
        if not self._flag[i]:
            self._flag[i] = True
            self._considered[i] = True
            self._remaining -= 1

    def nearest(self, i: int) -> int:
        if self._remaining == 0:
            return -1
        flag = self._flag
        row_i = self._ni[i]
        row_d = self._nd[i]
        last = len(row_i) - 1
        for a, j in enumerate(row_i):
            if flag[j]:
                continue
            dmin = row_d[a]
            # Exact only if no entry beyond the list could tie: the list must end farther
            # out than dmin, or hold every vector.
            if row_d[last] > dmin or self._full:
                best = j
                for b in range(a + 1, last + 1):
                    if row_d[b] != dmin:
                        break
                    jb = row_i[b]
                    if not flag[jb] and jb < best:
                        best = jb
                return best
            break
        return self._fallback(i)

    def _fallback(self, i: int) -> int:
        m = self._sub_idx.size
        if m - self._remaining > m // 2:
            self._sub_idx = np.flatnonzero(~self._considered)
            self._sub_tree = cKDTree(self._xy[self._sub_idx])
            m = self._sub_idx.size
        k = 16
        while True:
            kk = min(k, m)
            d, j = self._sub_tree.query(self._xy[i], k=kk)
            d = np.atleast_1d(d)
            gi = self._sub_idx[np.atleast_1d(j)]
            free = ~self._considered[gi]
            if free.any():
                dmin = d[int(np.argmax(free))]
                if d[-1] > dmin or kk == m:
                    return int(gi[free & (d == dmin)].min())
            if kk == m:
                return -1
            k *= 4


def cba1_clus(
    xy: np.ndarray,
    config: ClusConfig = ClusConfig(),
    search: Literal["kdtree", "naive"] = "kdtree",
) -> ClusResult:
    """Partition ``xy`` (N, 2 px) by procedure CBA1.CLUS (§2.3.1, steps 1-7).

    Step 7 (eigen-decomposition) is left to :func:`stats.cluster_stats`, which every later
    stage calls on the labels. Centres and covariances are updated incrementally (Welford) as
    steps 3c and 4c(iii) ask.
    """
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    if n == 0:
        empty = np.zeros(0)
        return ClusResult(np.zeros(0, dtype=np.intp), empty, empty)
    searcher: NearestUnconsidered = (
        KdTreeSearch(xy, config.neighbours) if search == "kdtree" else NaiveSearch(xy)
    )
    px: list[float] = xy[:, 0].tolist()
    py: list[float] = xy[:, 1].tolist()
    beta = config.beta
    eta = config.eta
    w = config.prior_weight
    prior = w * config.prior_std_px**2

    # Per-cluster state; Python lists for the scalar arithmetic of the walk, mirrored into
    # numpy arrays so step 4a can scan every centre in one vectorised expression.
    cnt: list[int] = []
    mx: list[float] = []
    my: list[float] = []
    sxx: list[float] = []
    sxy: list[float] = []
    syy: list[float] = []
    vth: list[float] = []
    cth: list[float] = []
    a_mx = np.zeros(n)
    a_my = np.zeros(n)
    a_cnt = np.zeros(n)
    a_sxx = np.zeros(n)
    a_sxy = np.zeros(n)
    a_syy = np.zeros(n)
    labels = np.full(n, -1, dtype=np.intp)
    lab: list[int] = [-1] * n

    def new_cluster(j: int) -> int:
        k = len(cnt)
        cnt.append(1)
        mx.append(px[j])
        my.append(py[j])
        sxx.append(0.0)
        sxy.append(0.0)
        syy.append(0.0)
        vth.append(config.v_th_init_px)
        cth.append(config.c_th_init)
        a_cnt[k] = 1
        a_mx[k] = px[j]
        a_my[k] = py[j]
        lab[j] = k
        return k

    def add(k: int, j: int) -> None:
        x, y = px[j], py[j]
        c = cnt[k] + 1
        dx = x - mx[k]
        dy = y - my[k]
        nmx = mx[k] + dx / c
        nmy = my[k] + dy / c
        sxx[k] += dx * (x - nmx)
        sxy[k] += dx * (y - nmy)
        syy[k] += dy * (y - nmy)
        cnt[k] = c
        mx[k] = nmx
        my[k] = nmy
        a_cnt[k] = c
        a_mx[k] = nmx
        a_my[k] = nmy
        a_sxx[k] = sxx[k]
        a_sxy[k] = sxy[k]
        a_syy[k] = syy[k]
        lab[j] = k

    def maha(k: int, x: float, y: float) -> float:
        den = cnt[k] + w
        a = (sxx[k] + prior) / den
        b = sxy[k] / den
        c = (syy[k] + prior) / den
        dx = x - mx[k]
        dy = y - my[k]
        d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / (a * c - b * b)
        return math.sqrt(max(d2, 0.0))

    i = 0
    new_cluster(i)
    searcher.mark(i)
    for _ in range(n - 1):
        j = searcher.nearest(i)
        xj, yj = px[j], py[j]
        vvd = math.hypot(px[i] - xj, py[i] - yj)
        cur = lab[i]
        if vvd <= vth[cur]:
            add(cur, j)
            vth[cur] = (1.0 - beta) * vth[cur] + beta * vvd
            cvd = maha(cur, xj, yj)
            if cvd > cth[cur] - eta:
                cth[cur] = cvd + eta
        else:
            kn = len(cnt)
            den = a_cnt[:kn] + w
            a = (a_sxx[:kn] + prior) / den
            b = a_sxy[:kn] / den
            c = (a_syy[:kn] + prior) / den
            dx = xj - a_mx[:kn]
            dy = yj - a_my[:kn]
            d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / (a * c - b * b)
            k = int(np.argmin(d2))
            cvd = math.sqrt(max(float(d2[k]), 0.0))
            if cvd <= cth[k]:
                add(k, j)
            else:
                new_cluster(j)
        searcher.mark(j)
        i = j
    labels[:] = lab
    return ClusResult(labels, np.asarray(vth, dtype=float), np.asarray(cth, dtype=float))
