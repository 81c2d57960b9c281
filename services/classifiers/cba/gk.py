"""Gustafson-Kessel fuzzy clustering for CBA-II (paper §2.4), vectorised numpy.

For K clusters with fuzzifier m, cluster volumes rho_i and data x_k in R^n (n = 2 here) each
iteration computes

    v_i  = sum_k u_ik^m x_k / sum_k u_ik^m                                 (centres)
    F_i  = sum_k u_ik^m (x_k - v_i)(x_k - v_i)^T / sum_k u_ik^m            (fuzzy covariance)
    A_i  = (rho_i det F_i)^(1/n) F_i^-1                                    (norm matrices)
    D_ik^2 = (x_k - v_i)^T A_i (x_k - v_i)
    u_ik = 1 / sum_j (D_ik / D_jk)^(2/(m-1))

until max |U_new - U| < tol or the iteration cap. The 2x2 algebra (eigenvalues, inverse,
determinant) is written out in closed form, in plain floats per cluster (K is a handful); the
(K, N) arithmetic runs vectorised.

Near-singular covariances (a cluster that has shrunk onto a few collinear vectors, which line
data produces often) are conditioned as Babuska, van der Veen and Kaymak (2002, "Improved
covariance estimation for Gustafson-Kessel clustering") do:

1. blend with the covariance F0 of the whole data set:
   F_i <- (1 - gamma) F_i + gamma (det F0)^(1/n) I;
2. cap the eigenvalue ratio: an eigenvalue below lambda_max / max_condition is raised to it
   along its own eigenvector.

Initialisation is deterministic for a given seed: k-means++ seeding of K centres with
``numpy.random.default_rng(seed)``, then the fuzzy partition those centres induce under the
Euclidean norm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GkConfig:
    """Gustafson-Kessel parameters; defaults from §2.4 and §3.1 where the paper fixes them."""

    n_clusters: int = 8
    """K, the number of clusters; §3.1 fixes it to 8 for Fig. 26."""
    fuzzifier: float = 2.0
    """m, the fuzziness exponent (the usual GK value; the paper does not vary it)."""
    rho: float = 1.0
    """rho_i, the cluster volume of every cluster."""
    tol: float = 1e-2
    """Stop when no membership changes by more than this between iterations. 0.01: CBA uses
    the hard (largest-membership) partition, which no longer changes once memberships move
    by less than this; a tighter tolerance doubles the iterations on the ring's windows
    without changing the labels."""
    max_iter: int = 100
    """Iteration cap."""
    gamma: float = 0.0
    """Babuska's weight of the data-covariance blend (0 = off; the cap alone suffices here)."""
    max_condition: float = 1e4
    """Babuska's cap on lambda_max / lambda_min of each F_i. 1e4 (a std ratio of 100) never
    binds on a line with sensor noise but keeps a cluster squeezed onto two or three exactly
    collinear vectors from producing an infinite norm."""
    min_var_px2: float = 1e-6
    """Absolute floor on lambda_max (px^2), for a cluster sitting on coincident vectors."""
    seed: int = 0
    """Seed of the k-means++ initialisation."""

    def __post_init__(self) -> None:
        if self.n_clusters < 1:
            raise ValueError(f"n_clusters must be >= 1, got {self.n_clusters}")
        if not self.fuzzifier > 1.0:
            raise ValueError(f"fuzzifier must be > 1, got {self.fuzzifier}")
        if not self.rho > 0:
            raise ValueError(f"rho must be > 0, got {self.rho}")
        if not self.tol > 0:
            raise ValueError(f"tol must be > 0, got {self.tol}")
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if not self.max_condition >= 1.0:
            raise ValueError(f"max_condition must be >= 1, got {self.max_condition}")
        if not self.min_var_px2 > 0:
            raise ValueError(f"min_var_px2 must be > 0, got {self.min_var_px2}")


@dataclass(frozen=True)
class GkResult:
    """Fuzzy partition and cluster prototypes."""

    memberships: np.ndarray
    """(K, N) u_ik; each column sums to 1."""
    centers: np.ndarray
    """(K, 2) v_i, px."""
    covariances: np.ndarray
    """(K, 2, 2) conditioned fuzzy covariances F_i, px^2."""
    iterations: int
    converged: bool

    @property
    def labels(self) -> np.ndarray:
        """(N,) hard assignment: the cluster of largest membership."""
        out: np.ndarray = np.argmax(self.memberships, axis=0)
        return out


def _kmeans_pp(xy: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    n = len(xy)
    centers = np.empty((k, 2))
    centers[0] = xy[rng.integers(n)]
    d2 = np.sum((xy - centers[0]) ** 2, axis=1)
    for c in range(1, k):
        total = d2.sum()
        j = int(rng.integers(n)) if total <= 0 else _draw(rng, d2 / total)
        centers[c] = xy[j]
        d2 = np.minimum(d2, np.sum((xy - centers[c]) ** 2, axis=1))
    return centers


def _draw(rng: np.random.Generator, p: np.ndarray) -> int:
    """``rng.choice(len(p), p=p)``, as numpy's Generator computes it (cumulative sum scaled by
    its last entry, one ``rng.random()``, ``searchsorted(side="right")``): the same index and
    the same generator state after, without the argument checks that cost more than the draw
    at these sizes. Those checks only reject a `p` that is not finite, which takes
    ``rng.choice`` itself (and its error)."""
    cdf = p.cumsum()
    if not math.isfinite(cdf[-1]):
        return int(rng.choice(len(p), p=p))
    cdf /= cdf[-1]
    return int(cdf.searchsorted(rng.random(), side="right"))


def _memberships(d2: np.ndarray, m: float) -> np.ndarray:
    d2 = np.maximum(d2, 1e-12)
    inv = d2 ** (-1.0 / (m - 1.0))
    out: np.ndarray = inv / inv.sum(axis=0, keepdims=True)
    return out


def _condition(
    a: list[float], b: list[float], c: list[float], config: GkConfig, f0_scale: float,
    sqrt_rho: float,
) -> np.ndarray:
    """Babuska's safeguards on the 2x2 covariances [[a, b], [b, c]] of every cluster.

    Returns (6, K): the rows c, 2 b, a of the conditioned covariances (the coefficients of the
    norm, in the order the distance uses them), their determinant, b, and the norm's scale
    sqrt(rho / det). Plain float arithmetic: for K ~ 8 clusters a loop costs half of two
    dozen numpy calls. Every operation is the elementwise one of the vectorised formula
    (numpy's ``x ** 2`` is ``x * x``; np.maximum propagates NaN, and ``bound if bound > x else
    x`` keeps a NaN x too, the bounds being NaN only when x is), so the numbers are the same.
    """
    g = config.gamma
    blend = g > 0.0
    keep = 1.0 - g
    g_f0 = g * f0_scale
    min_var = config.min_var_px2
    max_cond = config.max_condition
    c_row: list[float] = []
    b2_row: list[float] = []
    a_row: list[float] = []
    det_row: list[float] = []
    b_row: list[float] = []
    scale_row: list[float] = []
    for aq, bq, cq in zip(a, b, c, strict=True):
        if blend:
            aq = keep * aq + g_f0
            bq = keep * bq
            cq = keep * cq + g_f0
        half_tr = 0.5 * (aq + cq)
        diff = aq - cq
        rad = math.sqrt(0.25 * (diff * diff) + bq * bq)
        top = half_tr + rad
        lmax = min_var if min_var > top else top
        lmin = half_tr - rad
        floor = lmax / max_cond
        lmin_new = floor if floor > lmin else lmin
        # Raise lambda_min along its eigenvector: F + delta v v^T with v v^T = (F - lmax I) /
        # (lmin - lmax). Equal eigenvalues (or the lmax floor) make F isotropic: add delta I.
        delta = lmin_new - lmin
        gap = lmin - lmax
        if abs(gap) > 1e-12 * (1.0 if lmax < 1.0 else lmax):
            w = delta / gap
            iso = 0.0
        else:
            w = 0.0
            iso = delta
        b2 = bq + w * bq
        det = lmin_new * lmax
        # np.sqrt and a division by zero give inf or NaN where math raises.
        scale = (
            sqrt_rho / math.sqrt(det) if det > 0.0
            else float(np.divide(sqrt_rho, np.sqrt(np.float64(det))))
        )
        c_row.append(cq + w * (cq - lmax) + iso)
        b2_row.append(2.0 * b2)
        a_row.append(aq + w * (aq - lmax) + iso)
        det_row.append(det)
        b_row.append(b2)
        scale_row.append(scale)
    return np.array([c_row, b2_row, a_row, det_row, b_row, scale_row])


def gustafson_kessel(xy: np.ndarray, config: GkConfig = GkConfig()) -> GkResult:
    """Cluster ``xy`` (N, 2 px) into ``min(K, distinct points)`` fuzzy clusters (§2.4)."""
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    if n == 0:
        return GkResult(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((0, 2, 2)), 0, True)
    # Distinct rows counted as distinct complex numbers: the same count as
    # np.unique(xy, axis=0) (value comparison of both coordinates) at a quarter of its cost.
    k = min(config.n_clusters, len(np.unique(xy[:, 0] + 1j * xy[:, 1])))
    m = config.fuzzifier
    rng = np.random.default_rng(config.seed)
    centers = _kmeans_pp(xy, k, rng)
    u = _memberships(np.sum((xy[None, :, :] - centers[:, None, :]) ** 2, axis=2), m)
    d0 = xy - xy.mean(axis=0)
    f0_scale = float(np.sqrt(max(np.linalg.det(d0.T @ d0 / n), 0.0)))
    # Rows x and y contiguous: the same values, faster to broadcast against the centres.
    xy_rows = np.ascontiguousarray(xy.T)
    sqrt_rho = float(np.sqrt(config.rho))
    exponent = -1.0 / (m - 1.0)
    a = b = c = np.zeros(k)
    prod = np.empty((3, k, n))
    term = np.empty((k, n))
    converged = False
    iterations = 0
    # Each step below is an elementwise operation or reduction of the textbook form
    #   dx = x - v_x, dy = y - v_y; a = einsum(u^m, dx dx) / w, likewise b and c;
    #   d2 = scale * (c dx dx - 2 b dx dy + a dy dy), products left to right,
    # on the same operands in the same order, stacked so that one numpy call serves several
    # (the per-call overhead, not the arithmetic, dominates at K x N ~ 8 x 70). The stacked
    # einsum sums each (s, k) row over n as the einsum of that row alone does.
    for it in range(1, config.max_iter + 1):
        iterations = it
        um = u**m
        w = um.sum(axis=1)
        centers = (um @ xy) / w[:, None]
        d = xy_rows[:, None, :] - centers.T[:, :, None]  # [dx, dy], (2, K, N)
        dx, dy = d[0], d[1]
        np.multiply(dx, d, out=prod[:2])  # dx dx, dx dy
        np.multiply(dy, dy, out=prod[2])
        abc = np.einsum("kn,skn->sk", um, prod)
        abc /= w
        al, bl, cl = abc.tolist()
        rows = _condition(al, bl, cl, config, f0_scale, sqrt_rho)
        a, b, c = rows[2], rows[4], rows[0]
        # A_i = (rho det F_i)^(1/2) F_i^-1 with F^-1 = [[c, -b], [-b, a]] / det.
        d2 = rows[0][:, None] * dx
        d2 *= dx
        np.multiply(rows[1][:, None], dx, out=term)
        term *= dy
        d2 -= term
        np.multiply(rows[2][:, None], dy, out=term)
        term *= dy
        d2 += term
        d2 *= rows[5][:, None]
        # = _memberships(d2, m), on d2 in place.
        np.maximum(d2, 1e-12, out=d2)
        inv = d2**exponent
        u_new = inv / inv.sum(axis=0, keepdims=True)
        diff = u_new - u
        np.abs(diff, out=diff)
        delta = float(diff.max())
        u = u_new
        if delta < config.tol:
            converged = True
            break
    cov = np.stack([np.stack([a, b], axis=1), np.stack([b, c], axis=1)], axis=1)
    return GkResult(u, centers, cov, iterations, converged)
