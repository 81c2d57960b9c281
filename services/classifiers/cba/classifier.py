"""CBA-I and CBA-II as :class:`Classifier` s (paper §2.3, §2.4, §3.1).

Per sample both read the map builder's window (rows ``[x, y, t, beam]`` of the last five
samples, world frame) and cluster on x, y only (§2.3). They differ only in how the clusters
are formed:

- CBA-I: CBA1.CLUS (§2.3.1); the steady-state v_th of each cluster is the walk's own.
- CBA-II: Gustafson-Kessel with K = 8 (§2.4, §3.1), hard assignment by largest membership,
  then the reassignment of wrongly assigned vectors (§2.4). Its clusters have no walk, so
  the steady-state v_th that CCM needs is the mean nearest-neighbour spacing inside each
  cluster (where the forgetting-factor average of the walk settles), floored in CCM at the
  sensor-noise scale.

and share everything after: the noise rule drops outlier clusters, compatible clusters merge
(§2.3.2, Eqs. 4-5), merged dynamic objects are decoupled (§3.1), and each final cluster is
classified by its eigenvalue ratio, or time-based PEMD when it is line-like (§2.3.2-3).

Each reported :class:`Detection` carries the cluster centre (the mean over the window, the
paper's z_k), the extreme projections on the principal axis as endpoints, the label, its
confidence and the beams that saw it. Both classifiers keep no state between samples: the
window is the memory (rows with a non-finite coordinate are ignored).

Budget (issue #16): both cost more than linearly in the points of a window (the walk scans
every centre per step, CCM compares cluster pairs, GK iterates over all points and K
centres), so a window of more than ``max_points`` finite rows (default 7200: a 1440-beam
laser's five samples; settable, ``--set max_points=N`` or ``[params.cba1]``) is refused with
:class:`InputOverBudget` before any clustering; the node counts it as ``over_budget`` and
publishes an empty report for that sample (decision: docs/decisions/message-budgets.md).

Dense lasers (our addition, not the paper's): with ``beam_stride`` k > 1 both cluster only the
rows of beams 0, k, 2k, ... of the window. The budget then bounds those kept rows by
``max_points`` and the whole window by ``max_points`` x k (the node's check before joining). The
paper's ring has 24 sonars 15 deg apart; a laser 0.35 deg apart puts 40 times as many echoes
on an object, and the walk and the shared tail cost at least linearly in them. The kept beams
are renumbered so the decoupling reads them as neighbours, and the reports name the window's
own beam numbers. Bag runs set k from the scan's beam spacing
(``deploy.bag_fusion.classifier_settings``; decision: docs/decisions/cba-laser-beam-stride.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from services import scipy_parts
from services.classifiers.base import Classifier, Input, InputOverBudget, finite_rows
from services.types import Detection, Observation, PoseEstimate

from .classify import (
    ClassifyConfig,
    ClusterReport,
    classify_cluster,
    decouple,
    drop_noise,
    sensor_origin,
)
from .clus import ClusConfig, cba1_clus
from .gk import GkConfig, gustafson_kessel
from .merging import CcmConfig, merge_compatible
from .reassign import ReassignConfig, reassign
from .stats import clusters_from_labels, mean_nn_distance_px

MAX_POINTS = 1440 * 5
"""Default budget of both CBAs: every row of a 1440-beam laser's five-sample window
(docs/decisions/message-budgets.md)."""


@dataclass(frozen=True)
class Cba1Config:
    """Everything CBA-I is configured by."""

    clus: ClusConfig = field(default_factory=ClusConfig)
    """CBA1.CLUS, §2.3.1."""
    ccm: CcmConfig = field(default_factory=CcmConfig)
    """Compatible cluster merging, §2.3.2."""
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)
    """Noise rule, decoupling, CBA-I_CLAS and PEMD, §2.3.2-3, §3.1."""
    max_points: int = MAX_POINTS
    """Budget: the most finite window rows one sample may bring, of the kept beams with
    ``beam_stride`` > 1 (module doc)."""
    beam_stride: int = 1
    """Our addition for dense lasers: cluster only every ``beam_stride``-th beam of the window
    (module doc). 1, the paper's sonar ring, keeps every beam."""

    def __post_init__(self) -> None:
        for name, kind in (("clus", ClusConfig), ("ccm", CcmConfig), ("classify", ClassifyConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}")
        _check_budget(self.max_points)
        _check_stride(self.beam_stride)


@dataclass(frozen=True)
class Cba2Config:
    """Everything CBA-II is configured by."""

    gk: GkConfig = field(default_factory=GkConfig)
    """Gustafson-Kessel clustering, §2.4 (K = 8 as in §3.1)."""
    reassign: ReassignConfig = field(default_factory=ReassignConfig)
    """Reassignment of wrongly assigned vectors, §2.4."""
    ccm: CcmConfig = field(default_factory=CcmConfig)
    """Compatible cluster merging, §2.3.2."""
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)
    """Noise rule, decoupling, CBA-I_CLAS and PEMD, §2.3.2-3, §3.1."""
    max_points: int = MAX_POINTS
    """Budget: the most finite window rows one sample may bring, of the kept beams with
    ``beam_stride`` > 1 (module doc)."""
    beam_stride: int = 1
    """Our addition for dense lasers: cluster only every ``beam_stride``-th beam of the window
    (module doc). 1, the paper's sonar ring, keeps every beam."""

    def __post_init__(self) -> None:
        for name, kind in (
            ("gk", GkConfig),
            ("reassign", ReassignConfig),
            ("ccm", CcmConfig),
            ("classify", ClassifyConfig),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}")
        _check_budget(self.max_points)
        _check_stride(self.beam_stride)


def _check_stride(beam_stride: int) -> None:
    if isinstance(beam_stride, bool) or not isinstance(beam_stride, int) or beam_stride < 1:
        raise ValueError(f"beam_stride must be an integer >= 1, got {beam_stride!r}")


def _check_budget(max_points: int) -> None:
    if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
        raise ValueError(f"max_points must be an integer >= 1, got {max_points!r}")


def _within_budget(pts: np.ndarray, max_points: int, method: str) -> np.ndarray:
    if len(pts) > max_points:
        raise InputOverBudget(
            f"{method}: window of {len(pts)} points exceeds its budget of {max_points} "
            "(max_points)")
    return pts


@dataclass(frozen=True)
class Stages:
    """Every intermediate result of one CBA run on one window (for tests and diagnosis)."""

    points: np.ndarray
    """(N, 4) the finite rows of the window that were clustered (with ``beam_stride`` > 1,
    those of the kept beams); indices below refer to it."""
    labels: np.ndarray
    """(N,) cluster of every vector straight out of CBA1.CLUS or GK (+ reassignment)."""
    groups: tuple[np.ndarray, ...]
    """Index arrays after the noise rule and compatible cluster merging."""
    decoupled: tuple[np.ndarray, ...]
    """Index arrays after the dynamic decoupling of §3.1 (what is classified)."""
    reports: tuple[ClusterReport, ...]
    """The classified clusters, as the node publishes them."""


def _shared_tail(
    points: np.ndarray, labels: np.ndarray, v_th_px: np.ndarray, pose: PoseEstimate | None,
    ccm: CcmConfig, classify: ClassifyConfig,
) -> Stages:
    xy = points[:, :2]
    origin = sensor_origin(pose, classify)
    clusters = [
        c for c in clusters_from_labels(xy, labels) if c.n >= classify.min_points
    ]
    v_ss = [float(v_th_px[labels[c.indices[0]]]) for c in clusters]
    groups = drop_noise(
        merge_compatible(xy, points[:, 2], clusters, v_ss, ccm, points[:, 3]),
        classify.min_points,
    )
    decoupled = drop_noise(
        [
            d for g in groups
            for d in decouple(xy, points[:, 2], g, classify, points[:, 3], origin)
        ],
        classify.min_points,
    )
    # Most clusters pass merging and decoupling unchanged: their statistics are known.
    known = {c.indices.tobytes(): c for c in clusters}
    reports = [
        classify_cluster(
            xy, points[:, 2], points[:, 3], g, pose, classify,
            known.get(np.asarray(g, dtype=np.intp).tobytes()),
        )
        for g in decoupled
    ]
    return Stages(points, labels, tuple(groups), tuple(decoupled), tuple(reports))


def _empty(points: np.ndarray) -> Stages:
    return Stages(points, np.zeros(0, dtype=np.intp), (), (), ())


def cba1_stages(
    points: np.ndarray, pose: PoseEstimate | None, config: Cba1Config = Cba1Config()
) -> Stages:
    """The whole CBA-I chain on a window ``points`` (N, 4) with its intermediate results;
    :class:`InputOverBudget` beyond ``config.max_points`` rows or ``clus.max_clusters``."""
    # The whole window: max_points x beam_stride rows; the kept beams' rows: max_points
    # (_run_thinned).
    pts = _within_budget(finite_rows(points), config.max_points * config.beam_stride, "cba1")

    def run(rows: np.ndarray) -> Stages:
        if len(rows) == 0:
            return _empty(rows)
        res = cba1_clus(rows[:, :2], config.clus)
        return _shared_tail(rows, res.labels, res.v_th_px, pose, config.ccm, config.classify)

    return _run_thinned(pts, config.beam_stride, config.max_points, "cba1", run)


def cba1_analyse(
    points: np.ndarray, pose: PoseEstimate | None, config: Cba1Config = Cba1Config()
) -> list[ClusterReport]:
    """The whole CBA-I chain on a window ``points`` (N, 4): CLUS, noise, CCM, decoupling,
    classification. Report indices refer to the finite rows of ``points`` (with ``beam_stride`` > 1,
    to those of the kept beams: ``Stages.points``)."""
    return list(cba1_stages(points, pose, config).reports)


def cba2_labels(xy: np.ndarray, config: Cba2Config = Cba2Config()) -> np.ndarray:
    """GK hard labels after the §2.4 reassignment, renumbered 0..K'-1 (empty clusters gone)."""
    labels = reassign(xy, gustafson_kessel(xy, config.gk).labels, config.reassign)
    _, compact = np.unique(labels, return_inverse=True)
    out: np.ndarray = compact.reshape(-1)
    return out


def _every_kth_beam(pts: np.ndarray, stride: int) -> np.ndarray:
    """The rows of beams 0, k, 2k, ... with the beam column renumbered 0, 1, 2, ..., so that
    the decoupling's neighbouring-beam test (module doc of ``classify``) reads the kept beams
    as neighbours."""
    kept = pts[pts[:, 3] % stride == 0]
    kept[:, 3] //= stride
    return kept


def _beams_restored(stages: Stages, stride: int) -> Stages:
    """`stages` of a window thinned by :func:`_every_kth_beam` in the window's own beam
    numbers again (the points' beam column and every report's beams)."""
    points = stages.points.copy()
    points[:, 3] *= stride
    reports = tuple(replace(r, beams=tuple(b * stride for b in r.beams)) for r in stages.reports)
    return replace(stages, points=points, reports=reports)


def _run_thinned(pts: np.ndarray, stride: int, max_points: int, method: str,
                 run: Callable[[np.ndarray], Stages]) -> Stages:
    if stride == 1:
        return run(pts)
    kept = _within_budget(_every_kth_beam(pts, stride), max_points, method)
    return _beams_restored(run(kept), stride)


def cba2_stages(
    points: np.ndarray, pose: PoseEstimate | None, config: Cba2Config = Cba2Config()
) -> Stages:
    """The whole CBA-II chain on a window ``points`` (N, 4) with its intermediate results;
    :class:`InputOverBudget` beyond ``config.max_points`` rows."""
    # The whole window: max_points x beam_stride rows; the kept beams' rows: max_points
    # (_run_thinned).
    pts = _within_budget(finite_rows(points), config.max_points * config.beam_stride, "cba2")

    def run(rows: np.ndarray) -> Stages:
        if len(rows) == 0:
            return _empty(rows)
        xy = rows[:, :2]
        labels = cba2_labels(xy, config)
        v_ss = np.array(
            [mean_nn_distance_px(xy[labels == k]) for k in range(int(labels.max()) + 1)]
        )
        return _shared_tail(rows, labels, v_ss, pose, config.ccm, config.classify)

    return _run_thinned(pts, config.beam_stride, config.max_points, "cba2", run)


def cba2_analyse(
    points: np.ndarray, pose: PoseEstimate | None, config: Cba2Config = Cba2Config()
) -> list[ClusterReport]:
    """The whole CBA-II chain on a window ``points`` (N, 4): GK, reassignment, noise, CCM,
    decoupling, classification. Report indices refer to the finite rows of ``points`` (with
    ``beam_stride`` > 1, to those of the kept beams: ``Stages.points``)."""
    return list(cba2_stages(points, pose, config).reports)


def to_detection(report: ClusterReport) -> Detection:
    """The :class:`Detection` a node publishes for one classified cluster."""
    c = report.stats.center
    return Detection(
        center=(float(c[0]), float(c[1])),
        label=report.label,
        confidence=float(report.confidence),
        endpoints=report.endpoints,
        beams=report.beams,
    )


class _ClusteringClassifier(Classifier):
    """What CBA-I and CBA-II share: both cluster the map builder's window of the last five
    samples (§2.3, §2.4) with scipy's kd-tree, and both refuse a window of more than
    ``max_points`` × ``beam_stride`` points (:meth:`points_budget`)."""

    inputs: ClassVar[frozenset[Input]] = frozenset({"points", "pose"})
    config: Cba1Config | Cba2Config

    def warm_up(self) -> None:
        scipy_parts.warm_up("kd_tree")

    def points_budget(self) -> int | None:
        return self.config.max_points * self.config.beam_stride


class Cba1Classifier(_ClusteringClassifier):
    """CBA-I (§2.3): one-pass self-organising clustering of the last five samples."""

    name: ClassVar[str] = "cba1"
    config: Cba1Config

    def __init__(self, config: Cba1Config | None = None) -> None:
        self.config = config if config is not None else Cba1Config()

    def classify(self, obs: Observation) -> list[Detection]:
        return [to_detection(r) for r in cba1_analyse(obs.points, obs.pose, self.config)]


class Cba2Classifier(_ClusteringClassifier):
    """CBA-II (§2.4): Gustafson-Kessel clustering of the last five samples."""

    name: ClassVar[str] = "cba2"
    config: Cba2Config

    def __init__(self, config: Cba2Config | None = None) -> None:
        self.config = config if config is not None else Cba2Config()

    def classify(self, obs: Observation) -> list[Detection]:
        return [to_detection(r) for r in cba2_analyse(obs.points, obs.pose, self.config)]
