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
list of every vector and only falls back to a scan of the still-unconsidered vectors (a tree
over them for large N) when the whole list is used up (at a cluster's end). :class:`NaiveSearch` is
the O(N^2) reference it must agree with exactly: ties in distance go to the lowest index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from services.classifiers.base import InputOverBudget
from services.scipy_parts import kd_tree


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
    neighbours: int = 8
    """Length of the precomputed nearest-neighbour list per vector (search speed only: a
    longer list costs more to build, a shorter one falls back more often; decision:
    docs/decisions/cba-clus-neighbour-list.md)."""
    max_clusters: int = 512
    """Budget: the walk gives up (:class:`~services.classifiers.base.InputOverBudget`) once it
    has opened more clusters than this. Each step scans every centre, so the walk costs
    points x clusters; real 768-beam windows open at most ~51 (decision:
    docs/decisions/message-budgets.md)."""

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
        if self.max_clusters < 1:
            raise ValueError(f"max_clusters must be >= 1, got {self.max_clusters}")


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


_BRUTE_FALLBACK_MAX = 4096
"""Up to this many vectors a fallback query scans every unconsidered vector instead of a tree."""


class KdTreeSearch:
    """Nearest-unconsidered search over a k-d tree, exact and ~log N per query on average.

    Each vector's ``k`` nearest neighbours are found once in one batched query. A query walks
    that sorted list to its first unconsidered entry; only if every entry is considered (or a
    distance tie may continue past the list) does it fall back. Up to
    ``_BRUTE_FALLBACK_MAX`` vectors the fallback computes the distance to every unconsidered
    vector (one numpy pass, cheaper there than a tree query); beyond, it asks a second tree
    that holds just the vectors unconsidered when it was built, rebuilt once more than half
    of its vectors have been considered since, so the rebuilds cost O(N log N) in total.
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
        tree = kd_tree(xy)
        kk = min(k + 1, n)
        d, idx = tree.query(xy, k=kk)
        self._nd: list[list[float]] = np.asarray(d).reshape(n, kk).tolist()
        self._ni: list[list[int]] = np.asarray(idx).reshape(n, kk).tolist()
        self._full = kk == n
        self._sub_tree = tree
        self._sub_idx = np.arange(n)
        self._x = np.ascontiguousarray(xy[:, 0])
        self._y = np.ascontiguousarray(xy[:, 1])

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
        if self._n <= _BRUTE_FALLBACK_MAX:
            # One pass over the unconsidered vectors costs less than a tree query here. The
            # distance is the tree's own sqrt(dx^2 + dy^2) (same operations, same rounding),
            # and argmin's first minimum over ascending indices is the lowest index on ties.
            free = np.flatnonzero(~self._considered)
            dx = self._x[free] - self._x[i]
            dy = self._y[free] - self._y[i]
            return int(free[int(np.argmin(np.sqrt(dx * dx + dy * dy)))])
        m = self._sub_idx.size
        if m - self._remaining > m // 2:
            self._sub_idx = np.flatnonzero(~self._considered)
            self._sub_tree = kd_tree(self._xy[self._sub_idx])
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


_PLAIN_SCAN_MAX = 48
"""Most clusters for which step 4a scans the centres in plain floats rather than numpy."""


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
    nearest = searcher.nearest
    mark = searcher.mark
    px: list[float] = xy[:, 0].tolist()
    py: list[float] = xy[:, 1].tolist()
    beta = config.beta
    keep = 1.0 - beta
    eta = config.eta
    w = config.prior_weight
    prior = w * config.prior_std_px**2
    v_th0 = config.v_th_init_px
    c_th0 = config.c_th_init
    max_clusters = config.max_clusters
    # Step 4a's scan over the centres runs as plain floats, which equals np.argmin over the
    # same expression only while no distance is NaN (argmin would pick the first NaN). With
    # finite coordinates and prior below 1e50 every term is finite, so none can be; otherwise
    # (and for many clusters, where numpy's fixed cost pays off) the vectorised scan runs.
    plain_ok = bool(np.isfinite(xy).all()) and float(np.abs(xy).max()) < 1e50 and prior < 1e50

    # Per-cluster state as Python lists (numpy's per-call overhead dominates scalar updates):
    # count, centre, Welford sums, thresholds, and the regularised covariance
    # [[ra, rb], [rb, rc]] of stats.regularised_covariance with rb2 = 2 rb and its
    # determinant, recomputed only when the cluster changes.
    cnt: list[int] = [1]
    mx: list[float] = [px[0]]
    my: list[float] = [py[0]]
    sxx: list[float] = [0.0]
    sxy: list[float] = [0.0]
    syy: list[float] = [0.0]
    vth: list[float] = [v_th0]
    cth: list[float] = [c_th0]
    a0 = (0.0 + prior) / (1 + w)
    b0 = 0.0 / (1 + w)
    c0 = (0.0 + prior) / (1 + w)
    rb20 = 2.0 * b0
    det0 = a0 * c0 - b0 * b0
    ra: list[float] = [a0]
    rb2: list[float] = [rb20]
    rc: list[float] = [c0]
    rdet: list[float] = [det0]
    lab: list[int] = [-1] * n
    lab[0] = 0

    i = 0
    mark(0)
    # The walk is inlined (no helper calls per step) and keeps the operation order of
    # Welford's update and of the regularised Mahalanobis distance exactly: thresholds and
    # labels are compared bit for bit against earlier versions.
    for _ in range(n - 1):
        j = nearest(i)
        xj = px[j]
        yj = py[j]
        vvd = math.hypot(px[i] - xj, py[i] - yj)
        cur = lab[i]
        short = vvd <= vth[cur]
        if short:
            k = cur
        else:
            # Step 4a: the Mahalanobis-nearest centre.
            kn = len(cnt)
            k = -1
            if plain_ok and kn <= _PLAIN_SCAN_MAX:
                try:
                    dx = xj - mx[0]
                    dy = yj - my[0]
                    best = (rc[0] * dx * dx - rb2[0] * dx * dy + ra[0] * dy * dy) / rdet[0]
                    k = 0
                    for q in range(1, kn):
                        dx = xj - mx[q]
                        dy = yj - my[q]
                        d2 = (rc[q] * dx * dx - rb2[q] * dx * dy + ra[q] * dy * dy) / rdet[q]
                        if d2 < best:
                            best = d2
                            k = q
                except ZeroDivisionError:
                    k = -1
            if k < 0:
                dxa = xj - np.array(mx)
                dya = yj - np.array(my)
                d2a = (
                    np.array(rc) * dxa * dxa - np.array(rb2) * dxa * dya
                    + np.array(ra) * dya * dya
                ) / np.array(rdet)
                k = int(np.argmin(d2a))
                best = float(d2a[k])
            cvd = math.sqrt(max(best, 0.0))
            if not cvd <= cth[k]:
                # Step 4d: a new cluster with reset thresholds.
                if kn >= max_clusters:
                    raise InputOverBudget(
                        f"CBA1.CLUS: more than {max_clusters} clusters in a window of {n} "
                        "points (clus.max_clusters)")
                cnt.append(1)
                mx.append(xj)
                my.append(yj)
                sxx.append(0.0)
                sxy.append(0.0)
                syy.append(0.0)
                vth.append(v_th0)
                cth.append(c_th0)
                ra.append(a0)
                rb2.append(rb20)
                rc.append(c0)
                rdet.append(det0)
                lab[j] = len(cnt) - 1
                mark(j)
                i = j
                continue
        # Steps 3c / 4c(iii): vector j joins cluster k (Welford update).
        c1 = cnt[k] + 1
        mxk = mx[k]
        myk = my[k]
        dx = xj - mxk
        dy = yj - myk
        nmx = mxk + dx / c1
        nmy = myk + dy / c1
        s_xx = sxx[k] + dx * (xj - nmx)
        s_xy = sxy[k] + dx * (yj - nmy)
        s_yy = syy[k] + dy * (yj - nmy)
        cnt[k] = c1
        mx[k] = nmx
        my[k] = nmy
        sxx[k] = s_xx
        sxy[k] = s_xy
        syy[k] = s_yy
        den = c1 + w
        a = (s_xx + prior) / den
        b = s_xy / den
        c = (s_yy + prior) / den
        b2 = 2.0 * b
        det = a * c - b * b
        ra[k] = a
        rb2[k] = b2
        rc[k] = c
        rdet[k] = det
        lab[j] = k
        if short:
            # Step 3: adapt v_th (forgetting factor) and c_th (boundary parameter eta).
            vth[k] = keep * vth[k] + beta * vvd
            ddx = xj - nmx
            ddy = yj - nmy
            d2 = (c * ddx * ddx - b2 * ddx * ddy + a * ddy * ddy) / det
            # = math.sqrt(max(d2, 0.0)) without the call (max keeps d2 unless d2 < 0.0).
            cvd = 0.0 if d2 < 0.0 else math.sqrt(d2)
            if cvd > cth[k] - eta:
                cth[k] = cvd + eta
        mark(j)
        i = j
    return ClusResult(
        np.array(lab, dtype=np.intp), np.array(vth, dtype=float), np.array(cth, dtype=float)
    )
