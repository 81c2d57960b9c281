"""Cluster statistics shared by CBA-I and CBA-II: centre, covariance, principal axes.

Everything here is over plain ``(N, 2)`` arrays of world points in px. The covariance is the
maximum-likelihood one (divided by n), so the square roots of its eigenvalues are the standard
deviations along the principal axes that Table II of the paper lists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def regularised_covariance(
    n: int | np.ndarray, cov_px2: np.ndarray, prior_std_px: float, prior_weight: float
) -> np.ndarray:
    """Covariance shrunk towards an isotropic prior, for the Mahalanobis distance of §2.3.1.

    The paper does not say how a cluster of one or two vectors (zero or rank-one covariance)
    yields a Mahalanobis distance. We treat the prior as ``prior_weight`` pseudo-vectors spread
    isotropically with standard deviation ``prior_std_px``::

        Sigma_reg = (n * S + w * s0^2 * I) / (n + w)

    A fresh cluster then behaves like a disc of radius ~s0, and a grown one converges to its
    own covariance S while keeping a floor ~ s0^2 * w / n across a line, so a noise-free line
    never makes the distance infinite.

    Several clusters at once: ``n`` of shape (K, 1, 1) and ``cov_px2`` of shape (K, 2, 2).
    """
    prior = prior_weight * prior_std_px**2
    out: np.ndarray = (n * cov_px2 + prior * np.eye(2)) / (n + prior_weight)
    return out


@dataclass(frozen=True)
class ClusterStats:
    """One cluster's geometry: centre, covariance and its principal axes (§2.3.2)."""

    indices: np.ndarray
    """(n,) rows of the input point array that the cluster owns."""
    center: np.ndarray
    """(2,) mean of the owned points, px."""
    cov_px2: np.ndarray
    """(2, 2) maximum-likelihood covariance, px^2."""
    eigvals_px2: np.ndarray
    """(2,) eigenvalues in descending order: lambda_1 >= lambda_2."""
    eigvecs: np.ndarray
    """(2, 2) unit eigenvectors as columns, in the order of ``eigvals_px2``."""

    @property
    def n(self) -> int:
        return int(self.indices.size)

    @property
    def std_ratio(self) -> float:
        """sqrt(lambda_2) / sqrt(lambda_1), the shape measure of CBA-I_CLAS (§2.3.2)."""
        l1, l2 = float(self.eigvals_px2[0]), float(self.eigvals_px2[1])
        if l1 <= 0.0:
            return 0.0
        # math.sqrt and np.sqrt are both the correctly rounded square root; the argument is
        # >= 0 or NaN, where both agree too.
        return math.sqrt(max(l2, 0.0) / l1)

    @property
    def major_axis(self) -> np.ndarray:
        """phi_1, the first principal direction (along a line-like cluster)."""
        out: np.ndarray = self.eigvecs[:, 0]
        return out

    @property
    def minor_axis(self) -> np.ndarray:
        """phi_n, the eigenvector of the smallest eigenvalue (a line's normal)."""
        out: np.ndarray = self.eigvecs[:, 1]
        return out


def cluster_stats(xy: np.ndarray, indices: np.ndarray) -> ClusterStats:
    """Centre, covariance and descending eigen-decomposition of the points ``xy[indices]``.

    The 2x2 symmetric eigenproblem is solved in closed form (this runs for every cluster of
    every sample; a LAPACK call per cluster costs more than the whole arithmetic).
    """
    idx = np.asarray(indices, dtype=np.intp)
    return _stats_of_rows(idx, xy[idx])


def _stats_of_rows(idx: np.ndarray, pts: np.ndarray) -> ClusterStats:
    """:func:`cluster_stats` given the gathered rows ``pts`` = ``xy[idx]``, C-contiguous (as
    a gather makes them) so that the sums below run as they do on ``xy[idx]``."""
    n = max(len(pts), 1)
    center = pts.sum(axis=0) / n
    d = pts - center
    sxx = float(d[:, 0] @ d[:, 0]) / n
    sxy = float(d[:, 0] @ d[:, 1]) / n
    syy = float(d[:, 1] @ d[:, 1]) / n
    half_tr = 0.5 * (sxx + syy)
    rad = math.hypot(0.5 * (sxx - syy), sxy)
    l1 = half_tr + rad
    l2 = max(half_tr - rad, 0.0)
    # Major-axis direction: angle 0.5 * atan2(2 sxy, sxx - syy) (exact for any rad, and the
    # x axis for an isotropic cluster).
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    c, s_ = math.cos(phi), math.sin(phi)
    # One allocation for the three small arrays (each a contiguous view of it).
    buf = np.array([sxx, sxy, sxy, syy, max(l1, 0.0), l2, c, -s_, s_, c])
    return ClusterStats(
        indices=idx,
        center=center,
        cov_px2=buf[0:4].reshape(2, 2),
        eigvals_px2=buf[4:6],
        eigvecs=buf[6:10].reshape(2, 2),
    )


def clusters_from_labels(xy: np.ndarray, labels: np.ndarray) -> list[ClusterStats]:
    """One :class:`ClusterStats` per distinct non-negative label, in label order."""
    labels = np.asarray(labels)
    if labels.size == 0:
        return []
    # One stable sort groups the rows of every label, ascending within each: the same
    # indices as np.flatnonzero(labels == lab), with one gather for all clusters.
    order = np.argsort(labels, kind="stable")
    grouped = xy[order]
    sorted_labels = labels[order]
    cuts = np.flatnonzero(sorted_labels[1:] != sorted_labels[:-1]) + 1
    starts = [0, *cuts.tolist()]
    ends = [*starts[1:], int(labels.size)]
    first = sorted_labels[starts].tolist()
    return [
        _stats_of_rows(order[a:b].copy(), grouped[a:b])
        for a, b, lab in zip(starts, ends, first, strict=True)
        if lab >= 0
    ]


def mean_nn_distance_px(xy: np.ndarray) -> float:
    """Mean Euclidean distance from each point to its nearest other point (0 for < 2 points).

    Used as the steady-state v_th of a cluster that did not come out of CBA1.CLUS (CBA-II): the
    forgetting-factor average of §2.3.1 settles at the typical step of the nearest-vector walk,
    which is the nearest-neighbour spacing.
    """
    n = len(xy)
    if n < 2:
        return 0.0
    if n <= 64:
        # A cluster of a few dozen vectors: the full distance matrix costs less than building
        # a tree, and gives the same numbers (sqrt(dx^2 + dy^2), as the tree computes them).
        x = np.ascontiguousarray(xy[:, 0])
        y = np.ascontiguousarray(xy[:, 1])
        dx = x[:, None] - x
        dy = y[:, None] - y
        dx *= dx
        dy *= dy
        d2 = dx + dy
        np.fill_diagonal(d2, np.inf)
        return float(np.mean(np.sqrt(d2.min(axis=1))))
    from services.scipy_parts import kd_tree

    dist, _ = kd_tree(xy).query(xy, k=2)
    return float(np.mean(dist[:, 1]))
