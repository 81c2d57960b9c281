"""Reassignment of wrongly assigned feature vectors after GK clustering (paper §2.4, Fig. 26).

A vector X_i assigned to cluster O_i is wrongly assigned when (a) its closest other vector
belongs to a different cluster O_j and (b) X_i is Mahalanobis-closer to the centre of O_j than
to the centre of O_i. It then moves to O_j.

Choices where the paper is silent:

- The Mahalanobis distances use each hard cluster's own covariance, regularised exactly as in
  CBA1.CLUS (:func:`stats.regularised_covariance`), so a one- or two-vector cluster still has
  a finite metric.
- All vectors of one pass are judged against the statistics at the start of the pass and moved
  together (order independent). Passes repeat until nothing moves, at most ``max_passes``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.scipy_parts import kd_tree

from .stats import regularised_covariance


@dataclass(frozen=True)
class ReassignConfig:
    """Parameters of the §2.4 reassignment."""

    prior_std_px: float = 2.0
    """Isotropic prior std of the regularised covariance (as ClusConfig.prior_std_px)."""
    prior_weight: float = 2.0
    """Pseudo-vector weight of that prior (as ClusConfig.prior_weight)."""
    max_passes: int = 3
    """Repeat the pass while vectors still move, at most this often."""

    def __post_init__(self) -> None:
        if not self.prior_std_px > 0:
            raise ValueError(f"prior_std_px must be > 0, got {self.prior_std_px}")
        if not self.prior_weight > 0:
            raise ValueError(f"prior_weight must be > 0, got {self.prior_weight}")
        if self.max_passes < 1:
            raise ValueError(f"max_passes must be >= 1, got {self.max_passes}")


def _inverse_covariances(
    xy: np.ndarray, labels: np.ndarray, k: int, config: ReassignConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Centre and inverse regularised covariance (stats.regularised_covariance) per cluster.

    Each cluster's centre is the sum of its rows over their count and its scatter its own
    ``d.T @ d`` (the summation orders of those reductions depend on the operands, so each
    runs on the cluster's rows alone, as ``xy[labels == c]`` gave them); the differences,
    the regularisation and the 2x2 inverses run once over all clusters (the same LAPACK
    solve per matrix as one call each, so the same numbers).
    """
    sizes = np.bincount(labels, minlength=k)[:k]
    # Rows grouped by cluster, ascending within each: the rows of xy[labels == c], in order.
    grouped = xy[np.argsort(labels, kind="stable")]
    bounds = [0, *np.cumsum(sizes).tolist()]
    filled = [c for c in range(k) if bounds[c + 1] > bounds[c]]
    centers = np.full((k, 2), np.inf)
    for c in filled:
        # = mean(axis=0): numpy's mean is this sum divided by the count.
        centers[c] = grouped[bounds[c]:bounds[c + 1]].sum(axis=0) / (bounds[c + 1] - bounds[c])
    diff = grouped - np.repeat(centers, sizes, axis=0)
    scatter = np.empty((len(filled), 2, 2))
    for q, c in enumerate(filled):
        d = diff[bounds[c]:bounds[c + 1]]
        scatter[q] = d.T @ d
    n = sizes[filled][:, None, None]
    scatter /= n
    reg = regularised_covariance(n, scatter, config.prior_std_px, config.prior_weight)
    # An emptied cluster can attract nothing: an infinitely far centre (identity metric).
    inv = np.broadcast_to(np.eye(2), (k, 2, 2)).copy()
    inv[filled] = np.linalg.inv(reg)
    return centers, inv


def reassign(
    xy: np.ndarray, labels: np.ndarray, config: ReassignConfig = ReassignConfig()
) -> np.ndarray:
    """Labels after moving every wrongly assigned vector to its owner cluster (§2.4)."""
    xy = np.asarray(xy, dtype=float)
    labels = np.asarray(labels).copy()
    n = len(xy)
    if n < 2:
        return labels
    _, nn = kd_tree(xy).query(xy, k=2)
    nearest = nn[:, 1]
    k = int(labels.max()) + 1
    rows = np.arange(n)
    for _ in range(config.max_passes):
        other = labels[nearest]
        cand = np.flatnonzero(other != labels)
        if cand.size == 0:
            break
        centers, inv = _inverse_covariances(xy, labels, k, config)
        own = labels[cand]
        tgt = other[cand]
        d_own = xy[cand] - centers[own]
        d_tgt = xy[cand] - centers[tgt]
        m_own = np.einsum("ni,nij,nj->n", d_own, inv[own], d_own)
        m_tgt = np.einsum("ni,nij,nj->n", d_tgt, inv[tgt], d_tgt)
        move = m_tgt < m_own
        if not move.any():
            break
        labels[rows[cand[move]]] = tgt[move]
    return labels
