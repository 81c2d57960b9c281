"""What CBA-I and CBA-II share after clustering: noise rule, dynamic decoupling, CBA-I_CLAS.

- **Noise clusters** (§3.1, Fig. 23b): a cluster with fewer than ``min_points`` vectors is an
  outlier and is not reported. Our rule: three. A real object in the five-sample window is
  seen by at least one beam in most samples; an isolated echo, or a pair, is not an object.
- **Dynamic decoupling** (§3.1, Fig. 24): the vectors of a cluster are split by timestamp, and
  each sample's vectors into components. *Choice*: two vectors of one sample are linked when
  they are within the link distance *and* come from the same or neighbouring beams (the
  window's beam column): what tells two close walkers apart within one scan is a sensor
  between them that sees neither (as a scan segmenter would). The link distance is
  ``decouple_link_px`` near the robot and grows with range beyond 43 px
  (``decouple_link_rad``), since neighbouring sonars' echoes on a far wall lie a beam
  spacing, r tan 15 deg, apart (decision: docs/decisions/cba-decouple-link-range.md). Beam
  indices are compared without wrap-around, so an object straddling the last and first beam
  splits at that sample. If the cluster subdivides in more than two samples, the components
  of the first two successive subdivided samples seed the new clusters — each component of
  the later sample joins the seed with the nearest centroid (the paper's nearest-neighbour
  criterion) — and every other vector goes to the seed set it is Mahalanobis-closest to.
  (If no two subdivided samples are successive, the first two subdivided samples are used.)
- **CBA-I_CLAS** (§2.3.2): sqrt(lambda_2)/sqrt(lambda_1) > kappa = 0.3 is dynamic.
  Confidence is the margin |ratio - kappa| squashed into 0.5..1 by
  ``0.5 + 0.5 tanh(|ratio - kappa| / ratio_scale)``. *Choice*: a cluster whose major-axis
  std is below ``min_shape_std_px`` (one sonar rescanning one spot: a round blob of noise,
  ratio ~1) has no shape; its echoes stayed put over the window, so it is static.
- **Standing clusters are static** (our addition, in the spirit of §2.3.2-3): before any
  shape test, the cluster's vectors are split by timestamp and the per-sample centroids are
  fitted with a straight line in time (least squares); if that centroid speed is below
  ``min_speed_px_per_sample`` the cluster is static whatever its shape. The paper's premise is
  that a static object's echoes, rescanned over the five samples, stay on the object and
  enclose area only through the shape the object itself has, while a moving edge's echoes are
  displaced from sample to sample. A box corner seen over five samples is an L (ratio > kappa),
  an arc on a round post is broad too, and a beam entering or leaving a static wall jumps one
  end (PEMD); in all three each sample's echoes lie where the previous sample's lay, so the
  centroid stays put. The fit over all samples (not first against last) keeps one sample
  whose beams happen to hit other spots of the object from deciding. The threshold is half
  the slowest object speed of §2.1 (3 px/sample): a robot-induced slide of the echoes on a
  static surface is mostly below it, every object of the paper's speed range above it. A
  cluster seen in a single sample shows no motion and is static too. The test is skipped
  (the shape decides) when the cluster subdivides within some sample (the per-sample
  components of the decoupling above): it then holds more than one object, as when one
  walker reaches where another was (Fig. 24) in too few samples for the decoupling, and the
  centroid of a mixture can stand still while both move. It is skipped too when the
  centroids scatter about their fitted line by more than ``still_max_scatter_px`` (RMS): a
  standing object's centroid wanders only by the cone jitter and a beam entering or leaving,
  whereas a cluster holding one walker's early samples and another's late ones (Fig. 24,
  time-disjoint, so no sample subdivides) goes out and comes back. The threshold is not
  widened by the cone jitter r tan(cone/2): that jitter is not independent per sample (an
  echo keeps its ray while the geometry changes slowly) (decision:
  docs/decisions/cba-standing-cluster.md).
- **PEMD needs a steady centroid** (our addition): a PEMD verdict stands only if the
  per-sample centroids also travel, at least ``pemd_min_speed_px_per_sample`` along their
  least-squares line and scattering about it (RMS, corrected for the two fitted degrees of
  freedom) by at most ``pemd_max_scatter_ratio`` times that speed; otherwise the cluster is
  static with rule "unsteady". Beams entering and leaving a static surface, or every beam's
  hit landing a beam spacing along a slanted wall for a sample or two, pass the ends while
  the echoes as a whole jump once and stay; a moving edge carries its centroid with it in
  every sample, also one sliding along itself (its ends go, the middle follows). A cluster
  that subdivides (two objects at one instant) is exempt, as from the standing-cluster test
  (decision: docs/decisions/cba-pemd-steady-centroid.md).
- **Time-based PEMD** (§2.3.3 with MBA-PEMD of §2.2.2): a line-like cluster is dynamic if one
  of its ends passes the place its other end held ``eps < n_th`` samples earlier. Per sample
  t the cluster's vectors are projected on its principal axis phi_1, giving a rear
  ``lo(t)`` and front ``hi(t)``. Moving along +phi_1 means lo(t + eps) > lo(t) + L(t)/n;
  along -phi_1, hi(t + eps) < hi(t) - L(t)/n, with L = hi - lo. The services' own PEMD over
  endpoint histories (MBA) tracks objects between samples; here the history is the time
  component of the vectors of one cluster, so it is this small projection instead.
  The relation of Fig. 13(b) (length -> 1/n) and n_th are the MBA's, imported from
  :mod:`services.classifiers.mba.pemd` (``crossing_ratio``, ``n_th_samples``) so both methods
  judge an edge alike. Its ``pemd_over_history`` is not used: it tests x and y separately on
  endpoint tracks, whereas a cluster has one principal axis for all its samples, so here the
  test is the projection on that axis (the same inequality, rotation invariant).
  Choice where the paper is silent: a static edge whose visible ends are set by the beams,
  not by the object's corners, slides along itself as the robot drives past it. So the end
  must move farther than the robot itself moved along the edge's axis in those eps samples
  (from the pose's average speed and heading), and the distance to cross is floored at the
  cone jitter r tan(cone/2) (see ``ClassifyConfig.cone_rad``). Confidence: ``0.5 + 0.5
  tanh(excess / (L/n))``, excess being how far the end went beyond what was required.
  Limitation: a moving face tracked by a single sonar draws a line along the ray that a
  static wall at that slant, seen by the same sonar from the moving robot, draws as well;
  only clusters holding several sonars' tracks (merged by CCM form ii) resolve it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.classifiers.mba.pemd import PemdConfig, crossing_ratio, n_th_samples
from services.scipy_parts import kd_tree
from services.types import Label, PoseEstimate

from .stats import ClusterStats, cluster_stats, regularised_covariance

Rule = Literal["eigen", "still", "unsteady", "pemd"]


@dataclass(frozen=True)
class ClassifyConfig:
    """Noise rule, decoupling and CBA-I_CLAS parameters (§2.3.2, §2.3.3, §3.1)."""

    kappa: float = 0.3
    """CBA-I_CLAS threshold on sqrt(lambda_2)/sqrt(lambda_1) (§2.3.2)."""
    ratio_scale: float = 0.1
    """Width of the tanh squashing the ratio margin into a 0.5..1 confidence."""
    min_points: int = 3
    """Noise rule: clusters with fewer vectors are outliers and are dropped (§3.1)."""
    decouple_link_px: float = 15.0
    """Single-linkage distance inside one sample's vectors of a cluster (§3.1 decoupling);
    above the ring's beam spacing on a near object, below the gap between two objects."""
    decouple_link_rad: float = 0.35
    """With a pose, the link distance grows with range to ``decouple_link_rad`` x range (the
    pair's mean range from the robot) where that exceeds ``decouple_link_px``: neighbouring
    sonars' echoes on one surface facing the robot lie r tan 15 deg = 0.27 r apart on the
    ring, so a fixed distance splits every far wall into single beams. 0.35 leaves a margin
    for slanted surfaces and stays below ``decouple_link_px`` out to 43 px, where the walkers
    of Fig. 24 are. 0 disables the scaling (decision: docs/decisions/cba-decouple-link-range.md)."""
    decouple_min_split_samples: int = 3
    """Decouple when the cluster subdivides in at least this many samples ("more than
    two", §3.1)."""
    pemd: PemdConfig = field(default_factory=PemdConfig)
    """Fig. 13(b) relation, n_th and minimum edge length, shared with the MBA (§2.2.2)."""
    pemd_min_points_per_sample: int = 1
    """A sample contributes ends to PEMD only if it holds this many vectors of the cluster
    (one: on the sonar ring a narrow edge is often seen by a single beam per sample)."""
    pemd_min_shift_px: float = 4.0
    """Floor of the distance L/n an end must cross: above the ring's echo jitter after the
    cone correction (a few px), below what a walker covers in the n_th window."""
    cone_rad: float = float(np.deg2rad(10.0))
    """Full cone angle of the sensor (§2.1: 10 deg). The §3.3 cone-ray correction projects
    an echo through the centre or an edge ray, so from one sample to the next an echo at
    range r can jump r tan(cone/2) across its ray with no motion at all: the distance an end
    must cross in PEMD is floored at that, r taken from the robot to the cluster centre.
    (0 for a single-ray laser; the ring's value only makes PEMD a little stricter there.)"""
    pemd_grazing_sin: float = 0.34
    """|sin| below which the ray to a cluster counts as running along its axis (20 deg)."""
    min_shape_std_px: float = 2.0
    """A cluster whose major-axis std sqrt(lambda_1) is below this has no shape to judge: its
    spread is sensor noise and cone projection (one sonar rescanning one spot of a static
    object makes a round blob of ratio ~1). Its echoes stayed put over the window, so it is
    static. An object seen by one beam while moving >= 1.5 px/sample spreads its five echoes
    wider than this (std of 0, v, .., 4v is v sqrt 2); slower ones are missed."""
    min_speed_px_per_sample: float = 1.5
    """A cluster whose per-sample centroids move slower than this (least-squares fit over the
    window) is static whatever its shape: half the slowest object speed of §2.1 (3-6
    px/sample). 0 disables the test (module doc, "standing clusters")."""
    still_max_scatter_px: float = 3.5
    """The standing-cluster test applies only when the per-sample centroids lie within this
    RMS distance of their fitted line (module doc; decision:
    docs/decisions/cba-standing-cluster.md)."""
    pemd_min_speed_px_per_sample: float = 2.0
    """A PEMD verdict needs the per-sample centroids to move at least this fast along their
    fitted line (module doc, "PEMD needs a steady centroid"). 0 disables the requirement."""
    pemd_max_scatter_ratio: float = 0.75
    """... and to scatter about that line (RMS, px) by at most this fraction of that speed
    (px/sample)."""
    prior_std_px: float = 2.0
    """Regularisation of the decoupling Mahalanobis distance (as ClusConfig.prior_std_px)."""
    prior_weight: float = 2.0
    """Pseudo-vector weight of that prior (as ClusConfig.prior_weight)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.kappa < 1.0:
            raise ValueError(f"kappa must be in (0, 1), got {self.kappa}")
        if not self.ratio_scale > 0:
            raise ValueError(f"ratio_scale must be > 0, got {self.ratio_scale}")
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")
        if not self.decouple_link_px > 0:
            raise ValueError(f"decouple_link_px must be > 0, got {self.decouple_link_px}")
        if self.decouple_min_split_samples < 1:
            raise ValueError(
                f"decouple_min_split_samples must be >= 1, got {self.decouple_min_split_samples}"
            )
        if not isinstance(self.pemd, PemdConfig):
            raise ValueError(f"pemd must be a PemdConfig, got {type(self.pemd).__name__}")
        if self.pemd_min_points_per_sample < 1:
            raise ValueError(
                f"pemd_min_points_per_sample must be >= 1, got {self.pemd_min_points_per_sample}"
            )
        if not self.pemd_min_shift_px > 0:
            raise ValueError(f"pemd_min_shift_px must be > 0, got {self.pemd_min_shift_px}")
        if not 0.0 <= self.cone_rad < np.pi:
            raise ValueError(f"cone_rad must be in [0, pi), got {self.cone_rad}")
        if not 0.0 <= self.pemd_grazing_sin < 1.0:
            raise ValueError(f"pemd_grazing_sin must be in [0, 1), got {self.pemd_grazing_sin}")
        if not self.min_shape_std_px >= 0:
            raise ValueError(f"min_shape_std_px must be >= 0, got {self.min_shape_std_px}")
        if not self.min_speed_px_per_sample >= 0:
            raise ValueError(
                f"min_speed_px_per_sample must be >= 0, got {self.min_speed_px_per_sample}"
            )
        if not self.decouple_link_rad >= 0:
            raise ValueError(f"decouple_link_rad must be >= 0, got {self.decouple_link_rad}")
        if not self.pemd_min_speed_px_per_sample >= 0:
            raise ValueError(
                "pemd_min_speed_px_per_sample must be >= 0, "
                f"got {self.pemd_min_speed_px_per_sample}"
            )
        if not self.pemd_max_scatter_ratio > 0:
            raise ValueError(
                f"pemd_max_scatter_ratio must be > 0, got {self.pemd_max_scatter_ratio}"
            )
        if not self.still_max_scatter_px > 0:
            raise ValueError(f"still_max_scatter_px must be > 0, got {self.still_max_scatter_px}")
        if not self.prior_std_px > 0:
            raise ValueError(f"prior_std_px must be > 0, got {self.prior_std_px}")
        if not self.prior_weight > 0:
            raise ValueError(f"prior_weight must be > 0, got {self.prior_weight}")


@dataclass(frozen=True)
class ClusterReport:
    """One classified cluster."""

    stats: ClusterStats
    label: Label
    confidence: float
    rule: Rule
    """Which test decided: the eigenvalue ratio (also for noise-sized blobs), the standing
    centroid ("still"), PEMD on a line-like cluster, or PEMD overruled by an unsteady
    centroid ("unsteady", static)."""
    endpoints: tuple[tuple[float, float], tuple[float, float]]
    """Extreme projections on phi_1, lowest first."""
    beams: tuple[int, ...]


def drop_noise(groups: Sequence[np.ndarray], min_points: int) -> list[np.ndarray]:
    """The groups that are big enough to be objects (the noise rule)."""
    return [g for g in groups if g.size >= min_points]


def sample_components(
    xy: np.ndarray, t: np.ndarray, beams: np.ndarray, link_px: float,
    origin: np.ndarray | None = None, link_rad: float = 0.0,
) -> np.ndarray:
    """Component label of each vector, components formed within each sample separately: two
    vectors of one sample are linked when they come from the same or neighbouring beams *and*
    lie within ``link_px`` of each other or, given the sensor ``origin``, within
    ``max(link_px, link_rad x their mean range from it)`` (see module doc). Labels are 0..C-1,
    numbered in order of each component's smallest vector.

    With an origin, a window of more than 64 vectors, or any with one echo per beam and
    sample (all the map builder makes), links only neighbours in (t, beam) order
    (:func:`_sorted_runs`); a small window with two echoes of one beam in one sample links
    every such pair."""
    n = len(xy)
    if n < 2:
        return np.zeros(n, dtype=np.intp)
    rng = np.hypot(xy[:, 0] - origin[0], xy[:, 1] - origin[1]) if origin is not None else None
    if rng is not None and (n > 64 or _one_echo_per_beam(t, beams)):
        return _sorted_runs(xy, t, beams, rng, link_px, link_rad)
    if n <= 64:
        d = xy[:, None, :] - xy[None, :, :]
        close = np.einsum("ijk,ijk->ij", d, d) <= link_px * link_px
        if rng is not None:
            reach = np.maximum(link_px, link_rad * 0.5 * (rng[:, None] + rng[None, :]))
            close |= np.einsum("ijk,ijk->ij", d, d) <= reach * reach
        close &= t[:, None] == t[None, :]
        close &= np.abs(beams[:, None] - beams[None, :]) <= 1
        # Union-find over the few dozen links in plain Python, each set rooted at its smallest
        # member, so components are numbered in order of their smallest vector (as the
        # sparse-graph path below numbers them); scipy's machinery costs more at this size.
        ii, jj = np.nonzero(np.triu(close, 1))
        root = list(range(n))
        for a, b in zip(ii.tolist(), jj.tolist(), strict=True):
            while root[a] != a:
                a = root[a]
            while root[b] != b:
                b = root[b]
            if a != b:
                root[max(a, b)] = min(a, b)
        comp_of: dict[int, int] = {}
        small = np.empty(n, dtype=np.intp)
        for v in range(n):
            r = v
            while root[r] != r:
                r = root[r]
            small[v] = comp_of.setdefault(r, len(comp_of))
        return small
    pairs = kd_tree(xy).query_pairs(link_px, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    keep = (t[i] == t[j]) & (np.abs(beams[i] - beams[j]) <= 1)
    from scipy.sparse import csr_matrix  # only here: the large-window path
    from scipy.sparse.csgraph import connected_components

    graph = csr_matrix((np.ones(int(keep.sum())), (i[keep], j[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    out: np.ndarray = labels.astype(np.intp)
    return out


def _one_echo_per_beam(t: np.ndarray, beams: np.ndarray) -> bool:
    """Whether no two vectors share a sample and a beam (as the map builder's windows are)."""
    keys = t * (float(np.max(np.abs(beams))) * 2.0 + 3.0) + beams
    return bool(np.unique(keys).size == keys.size)


def _sorted_runs(
    xy: np.ndarray, t: np.ndarray, beams: np.ndarray, rng: np.ndarray, link_px: float,
    link_rad: float,
) -> np.ndarray:
    """:func:`sample_components` with a sensor origin, for more than 64 vectors or any window
    with one echo per beam and sample.

    Neighbouring beams of one sample are consecutive in (t, beam) order, so only those
    consecutive pairs can link, and the components are the runs of that order between
    two unlinked neighbours: one cumulative sum, no graph. They are numbered in order of
    their smallest vector, as the pairwise path and a graph search number them. (With one echo
    per beam and sample, the pairwise path's links are exactly these: its linked pairs lie on
    neighbouring beams of one sample, so they are neighbours in this order.)"""
    order = np.lexsort((beams, t))
    i, j = order[:-1], order[1:]
    gap = xy[i] - xy[j]
    reach = np.maximum(link_px, link_rad * 0.5 * (rng[i] + rng[j]))
    keep = np.einsum("ij,ij->i", gap, gap) <= reach * reach
    keep &= (t[i] == t[j]) & (np.abs(beams[i] - beams[j]) <= 1)
    run = np.empty(len(order), dtype=np.intp)
    run[order] = np.concatenate(([0], np.cumsum(~keep)))
    _, first = np.unique(run, return_index=True)  # each run's smallest vector, by run
    rank = np.empty(len(first), dtype=np.intp)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    out: np.ndarray = rank[run]
    return out


def decouple(
    xy: np.ndarray, t: np.ndarray, indices: np.ndarray, config: ClassifyConfig = ClassifyConfig(),
    beams: np.ndarray | None = None, origin: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Split a cluster that holds several dynamic objects (§3.1, Fig. 24); see module doc.

    ``beams`` (each vector's beam index) enables the neighbouring-beam condition of the
    per-sample components; without it only the distance links.
    """
    tt = t[indices]
    # Per-sample counts over the samples present (ranks, so every array is sized by the
    # input, never by the window's time span: issue #16), and no sample with two vectors
    # means nothing can subdivide (the common case, decided before any work).
    t_seen, t_idx = np.unique(tt, return_inverse=True)
    t_idx = t_idx.reshape(-1).astype(np.intp)
    if int(np.count_nonzero(np.bincount(t_idx) >= 2)) < config.decouple_min_split_samples:
        return [indices]
    pts = xy[indices]
    bb = beams[indices] if beams is not None else np.zeros(len(indices))
    comp = sample_components(
        pts, tt, bb, config.decouple_link_px, origin, config.decouple_link_rad
    )
    n_t = len(t_seen)
    pair_keys = np.unique(comp * n_t + t_idx)
    parts_per_t = np.bincount(pair_keys % n_t, minlength=n_t)
    split_t = np.flatnonzero(parts_per_t >= 2)
    if split_t.size < config.decouple_min_split_samples:
        return [indices]
    split: list[tuple[float, list[np.ndarray]]] = []
    for u in split_t.tolist():
        local = np.flatnonzero(t_idx == u)
        labs = np.unique(comp[local])
        split.append((float(t_seen[u] - t_seen[0]), [local[comp[local] == c] for c in labs]))
    first = 0
    for a in range(len(split) - 1):
        if split[a + 1][0] - split[a][0] <= 1.0 + 1e-9:
            first = a
            break
    seeds = [list(c) for c in split[first][1]]
    seed_centres = np.array([pts[c].mean(axis=0) for c in split[first][1]])
    for part in split[first + 1][1]:
        near = int(np.argmin(np.linalg.norm(seed_centres - pts[part].mean(axis=0), axis=1)))
        seeds[near].extend(part.tolist())
    owner = np.full(len(pts), -1, dtype=np.intp)
    d2 = np.empty((len(seeds), len(pts)))
    for k, members in enumerate(seeds):
        m = np.asarray(members, dtype=np.intp)
        owner[m] = k
        centre = pts[m].mean(axis=0)
        d = pts[m] - centre
        cov = regularised_covariance(
            len(m), d.T @ d / len(m), config.prior_std_px, config.prior_weight
        )
        diff = pts - centre
        d2[k] = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
    rest = owner < 0
    owner[rest] = np.argmin(d2[:, rest], axis=0)
    return [indices[owner == k] for k in range(len(seeds)) if np.any(owner == k)]


def sensor_origin(pose: PoseEstimate | None, config: ClassifyConfig) -> np.ndarray | None:
    """Where the per-sample components measure range from (the robot's current position; the
    window spans five samples, a few px of travel). None without a pose or without scaling."""
    if pose is None or config.decouple_link_rad == 0.0:
        return None
    return np.array([pose.x, pose.y])


def squash(margin: float, scale: float) -> float:
    """Map a non-negative margin to a confidence in 0.5..1."""
    return float(0.5 + 0.5 * np.tanh(max(margin, 0.0) / scale))


def static_slide_px(axis: np.ndarray, center: np.ndarray, pose: PoseEstimate | None,
                    grazing_sin: float) -> float:
    """Along-axis shift per sample of the echoes of a *static* surface lying along ``axis``.

    A beam of fixed bearing from a robot that moves by d hits a static line (tangent tau,
    normal n) at a point shifted by d - (d.n)/(r.n) r, r being the ray direction. Its part along
    tau is what a static wall's ends slide by each sample. When the ray from the robot to the
    cluster runs nearly along the axis (|r.n| < grazing_sin), the cluster cannot be a surface
    along its axis seen by that ray; it is the track of the echoes on a face across the axis,
    and a static face's echoes do not move: 0.
    """
    if pose is None:
        return 0.0
    tau = axis
    n = np.array([-axis[1], axis[0]])
    d = pose.v * np.array([np.cos(pose.theta_rad), np.sin(pose.theta_rad)])
    r = center - np.array([pose.x, pose.y])
    norm = float(np.hypot(r[0], r[1]))
    if norm <= 0.0:
        return 0.0
    r = r / norm
    rn = float(r @ n)
    if abs(rn) < grazing_sin:
        return 0.0
    return float(d @ tau - (d @ n) * (r @ tau) / rn)


def centroid_motion(xy: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(speed px/sample, RMS scatter px) of a cluster's per-sample centroids about the
    least-squares line through them against time. (0, 0) when one sample holds every vector
    (no motion can be seen)."""
    # Timestamps are sample indices: bincount over their ranks groups them in one pass, sized
    # by the samples present, never by the time span between them (issue #16).
    t_seen, t_idx = np.unique(t, return_inverse=True)
    if t_seen.size < 2:
        return 0.0, 0.0
    t_idx = t_idx.reshape(-1)
    counts = np.bincount(t_idx).astype(float)
    ts = (t_seen - t_seen[0]).astype(float)
    cx = np.bincount(t_idx, weights=xy[:, 0]) / counts
    cy = np.bincount(t_idx, weights=xy[:, 1]) / counts
    # Every sample weighs the same, however many beams saw the object in it: the centroid
    # of each sample is one observation of where the object is.
    dt = ts - ts.mean()
    den = float(dt @ dt)
    vx = float(dt @ (cx - cx.mean())) / den
    vy = float(dt @ (cy - cy.mean())) / den
    rx = cx - cx.mean() - vx * dt
    ry = cy - cy.mean() - vy * dt
    return math.hypot(vx, vy), math.sqrt(float(rx @ rx + ry @ ry) / ts.size)


def line_scatter_px(rms_px: float, t: np.ndarray) -> float:
    """The scatter of per-sample centroids about their fitted line, corrected for the two
    degrees of freedom the fit used (sqrt(SSR / (m - 2)) over m samples): three centroids fit
    a line nearly as well as two, so few samples must not look steady. inf below three."""
    m = int(np.unique(t).size)
    return math.inf if m < 3 else rms_px * math.sqrt(m / (m - 2))


def subdivides(
    xy: np.ndarray, t: np.ndarray, beams: np.ndarray, link_px: float,
    origin: np.ndarray | None = None, link_rad: float = 0.0,
) -> bool:
    """Whether some sample's vectors of a cluster fall into two or more per-sample components
    (:func:`sample_components`): the cluster then holds several objects at that instant."""
    t_seen, t_idx = np.unique(t, return_inverse=True)  # ranks: sized by the input
    t_idx = t_idx.reshape(-1)
    if not np.any(np.bincount(t_idx) >= 2):
        return False
    comp = sample_components(xy, t, beams, link_px, origin, link_rad)
    n_t = len(t_seen)
    pairs = np.unique(comp * n_t + t_idx)
    return bool(np.any(np.bincount(pairs % n_t, minlength=n_t) >= 2))


def pemd_time(
    xy: np.ndarray, t: np.ndarray, stats: ClusterStats, pose: PoseEstimate | None,
    config: ClassifyConfig = ClassifyConfig(),
) -> float | None:
    """Time-based PEMD on one line-like cluster (§2.3.3); the confidence if dynamic, else None.

    ``xy`` and ``t`` are the cluster's own vectors and timestamps. Per sample the rear and
    front ends are the extreme projections on phi_1 (one vector: both ends at it). For each
    pair of samples eps < n_th apart, an end of a static edge either stays (a corner) or
    slides as the beams do (:func:`static_slide_px`); only motion beyond both counts. The edge
    is dynamic when the rear end gets past rear + L/n, or the front end before front - L/n,
    L/n floored at ``pemd_min_shift_px`` so echo jitter alone cannot pass. Our addition: the
    other end must have moved as far the same way, since on the ring a beam entering or
    leaving a static edge jumps one end by a beam spacing while a moving edge carries both.
    """
    axis = stats.major_axis
    order = np.argsort(t, kind="stable")
    s = ((xy - stats.center) @ axis)[order]
    ts_sorted = t[order]
    starts = np.flatnonzero(np.r_[True, ts_sorted[1:] != ts_sorted[:-1]])
    sizes = np.diff(np.r_[starts, ts_sorted.size])
    keep = sizes >= config.pemd_min_points_per_sample
    if int(keep.sum()) < 2:
        return None
    ts: list[float] = ts_sorted[starts][keep].tolist()
    lo: list[float] = np.minimum.reduceat(s, starts)[keep].tolist()
    hi: list[float] = np.maximum.reduceat(s, starts)[keep].tolist()
    slide = static_slide_px(axis, stats.center, pose, config.pemd_grazing_sin)
    jitter = 0.0
    if pose is not None:
        range_px = float(np.hypot(stats.center[0] - pose.x, stats.center[1] - pose.y))
        jitter = range_px * float(np.tan(0.5 * config.cone_rad))
    floor = max(config.pemd_min_shift_px, jitter)
    best: float | None = None
    for a in range(len(ts)):
        length = hi[a] - lo[a]
        need = max(length * crossing_ratio(length, config.pemd), floor)
        n_th = n_th_samples(max(length, need), config.pemd)
        for b in range(a + 1, len(ts)):
            eps = ts[b] - ts[a]
            if eps >= n_th:
                break
            # A static end either stays (the object's corner) or slides with the beams, so
            # only motion outside [min(0, slide), max(0, slide)] counts. Both ends must move:
            # a beam entering or leaving a static edge jumps one end, a moving edge carries
            # both.
            expected = slide * eps
            top, bottom = max(0.0, expected), min(0.0, expected)
            forward = min(lo[b] - lo[a], hi[b] - hi[a]) - top
            backward = bottom - max(lo[b] - lo[a], hi[b] - hi[a])
            moved = max(forward, backward)
            excess = moved - need
            if excess > 0.0:
                conf = squash(excess, need)
                best = conf if best is None else max(best, conf)
    return best


def classify_cluster(
    xy: np.ndarray, t: np.ndarray, beams: np.ndarray, indices: np.ndarray,
    pose: PoseEstimate | None, config: ClassifyConfig = ClassifyConfig(),
    stats: ClusterStats | None = None,
) -> ClusterReport:
    """CBA-I_CLAS (§2.3.2) then, for a line-like cluster, time-based PEMD (§2.3.3).

    ``stats`` may pass ``cluster_stats(xy, indices)`` when the caller already has it (a
    cluster that came through merging and decoupling unchanged)."""
    st = stats if stats is not None else cluster_stats(xy, indices)
    ratio = st.std_ratio
    pts = xy[indices]
    tt = t[indices]
    s = (pts - st.center) @ st.major_axis
    e0 = st.center + st.major_axis * float(s.min())
    e1 = st.center + st.major_axis * float(s.max())
    endpoints = ((float(e0[0]), float(e0[1])), (float(e1[0]), float(e1[1])))
    beam_ids = tuple(sorted({int(b) for b in beams[indices]}))
    label: Label
    rule: Rule = "eigen"
    major_std_px = float(np.sqrt(st.eigvals_px2[0]))
    origin = sensor_origin(pose, config)
    split: list[bool] = []

    def holds_several() -> bool:
        # Asked by the standing-cluster test and again by PEMD's steadiness: computed once.
        if not split:
            split.append(subdivides(pts, tt, beams[indices], config.decouple_link_px, origin,
                                    config.decouple_link_rad))
        return split[0]

    speed_px, scatter_px = centroid_motion(pts, tt)
    if major_std_px < config.min_shape_std_px:
        # Five samples' echoes within the noise: the object did not move, and the ratio of
        # noise says nothing (see ClassifyConfig.min_shape_std_px).
        label = "static"
        conf = squash(1.0 - major_std_px / config.min_shape_std_px, 0.5)
    elif (
        speed_px < config.min_speed_px_per_sample
        and scatter_px <= config.still_max_scatter_px
        and not holds_several()
    ):
        # The echoes stayed where they were in every sample: a static object's own shape
        # (a box corner, a post's arc) or beams entering and leaving a static edge
        # (ClassifyConfig.min_speed_px_per_sample).
        label, rule = "static", "still"
        conf = squash(1.0 - speed_px / config.min_speed_px_per_sample, 0.5)
    elif ratio > config.kappa:
        label = "dynamic"
        conf = squash(ratio - config.kappa, config.ratio_scale)
    else:
        pemd = pemd_time(pts, tt, st, pose, config)
        label = "static"
        conf = squash(config.kappa - ratio, config.ratio_scale)
        if pemd is not None:
            steady = (
                speed_px >= config.pemd_min_speed_px_per_sample
                and line_scatter_px(scatter_px, tt) <= config.pemd_max_scatter_ratio * speed_px
            ) or holds_several()
            if steady:
                label, conf, rule = "dynamic", pemd, "pemd"
            else:
                # The ends passed, but the echoes as a whole did not travel: beams entering
                # and leaving a static surface. Half confidence: the two cues disagree.
                rule, conf = "unsteady", 0.5
    return ClusterReport(st, label, conf, rule, endpoints, beam_ids)
