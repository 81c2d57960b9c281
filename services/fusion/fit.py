"""Fit the evidence rule's table (services/fusion/core.py) from recorded per-method reports.

The evidence rule is naive Bayes over the methods (core module docstring): a candidate's
log-odds of being dynamic is ``bias + sum_m evidence[m][vote_m]``, a silent method adding 0.
That is a logistic model with, per method, one indicator for a ``dynamic`` and one for a
``static`` vote; this module fits it by maximum likelihood on candidates built exactly as
fusion builds them (:func:`services.fusion.core.associate`, a dynamic-only method's silence a
``static`` vote, a rotation-sensitive method's ratios scaled by ``rotation_weight_factor``
while |omega| exceeds ``rotation_threshold_rad``). The joint fit (not one likelihood ratio per
method) accounts for methods that err together, as CBA-I and CBA-II do (shared clustering).

A candidate's truth is the label of the true object whose boundary is nearest its centre
(design §7's 15 px gate, ``association_gate_px``), ``static`` when none is that near (a
dynamic claim there is a false alarm). Constraints and conventions: a ``dynamic`` vote
carries >= 0 and a ``static`` one <= 0 (FusionConfig's own check); a dynamic-only method's
silence carries 0 (its silence and its report always sum to one, so with the bias the
silence is not identifiable; paper §2.1: STA reports only dynamic objects); a small L2
penalty (``l2``) keeps a rarely seen vote finite. Everything is rounded to ``DECIMALS``
places, so the written table is the same on every run and machine the optimiser agrees to
that precision on (decision: docs/decisions/fusion-evidence-table.md).

The ``track`` rule's model (:class:`services.fusion.track_model.TrackModel`) is fitted after
the table, by :func:`fit_track_model` (:func:`track_rows`, then :func:`fit_forest`;
``dynobs fit fusion`` calls the two itself, so as to record the rows in between:
:mod:`deploy.fit_rows`): fusion (with the fitted table) runs over each scene's
samples in order; at every update of a track its :func:`services.fusion.core.track_features`
are one row and the truth at the track's updated position (the same rule as a candidate's)
its label. The tracker's association and the features do not depend on any label, so the
model is not fitted on its own decisions. The model is gradient-boosted trees
(scikit-learn's ``HistGradientBoostingClassifier``, :data:`FOREST`), on one thread so that
the same rows give the same trees on every machine (decision:
docs/decisions/fusion-track-forest.md). scikit-learn is needed here only; fusion walks the
exported trees with numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from services.fusion.core import (
    TRACK_FEATURES,
    Fusion,
    FusionConfig,
    _Decision,
    _Track,
    associate,
)
from services.fusion.track_model import TrackModel
from services.types import Detection, PoseEstimate, ScanData
from sim.scoring import TruthFrame

__all__ = ["DECIMALS", "FOREST", "EvidenceFit", "FitSample", "TrackFit", "candidate_rows",
           "export_forest", "fit_evidence", "fit_forest", "fit_table", "fit_track_model",
           "track_fit_config", "track_rows", "vote_row"]

DECIMALS = 2
"""Places the fitted log-likelihood ratios are rounded to."""
FOREST = {"max_iter": 400, "learning_rate": 0.1, "max_leaf_nodes": 15,
          "early_stopping": False, "random_state": 0}
"""The track model's ``HistGradientBoostingClassifier`` settings (scikit-learn's defaults
but for these). The leaves and the rate were set by hand; the tree count was chosen on dev
(fitted on seed 1000, judged on seed 1001): docs/decisions/fusion-track-forest.md,
docs/decisions/fusion-fit-rows.md."""


@dataclass(frozen=True)
class FitSample:
    """One sample's inputs to fusion and its ground truth."""

    reports: Mapping[str, Sequence[Detection]]
    """Exactly the methods that answered, with the objects each reported."""
    omega_rad: float
    """The estimated turn rate fusion is fed (the map builder's, never the truth)."""
    frame: TruthFrame
    scan: ScanData | None = field(default=None, compare=False)
    """The sample's scan, for the track model's free-space features (None: both 0); not
    compared (its arrays have no single truth value)."""
    pose: PoseEstimate | None = None
    """The map builder's pose of the sample, with the scan."""



@dataclass(frozen=True)
class EvidenceFit:
    """The fitted table and what it was fitted on."""

    evidence: dict[str, tuple[float, float]]
    bias: float
    candidates: int
    dynamic: int
    log_loss: float
    """Mean negative log-likelihood of the rounded table on the candidates."""


def _truth_dynamic(frame: TruthFrame, center: np.ndarray, gate_px: float) -> bool:
    best, best_d = None, math.inf
    for obj in frame.objects:
        d = obj.distance_px((float(center[0]), float(center[1])))
        if d < best_d:
            best, best_d = obj, d
    return best is not None and best_d <= gate_px and best.dynamic


def vote_row(members: Mapping[str, Detection], answered: Sequence[str], methods: Sequence[str],
             config: FusionConfig, rotating: bool) -> np.ndarray:
    """One candidate's row of the design matrix, (2M,): per method of `methods`, its dynamic
    and its static vote, as fusion counts them (a dynamic-only method of `answered` that is
    silent votes static; a rotation-sensitive method's vote scaled while `rotating`)."""
    index = {m: i for i, m in enumerate(methods)}
    x = np.zeros(2 * len(methods))
    votes = {m: d.label for m, d in members.items()}
    for m in answered:
        if m not in votes and m in config.dynamic_only:
            votes[m] = "static"
    for m, label in votes.items():
        scale = (config.rotation_weight_factor
                 if rotating and m in config.rotation_sensitive else 1.0)
        x[2 * index[m] + (0 if label == "dynamic" else 1)] = scale
    return x


def candidate_rows(samples: Sequence[FitSample], methods: Sequence[str],
                   config: FusionConfig) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2M) design matrix (:func:`vote_row`) and (N,) truth (1 = dynamic) of every fused
    candidate of `samples`."""
    rows: list[np.ndarray] = []
    truth: list[float] = []
    for s in samples:
        rotating = abs(s.omega_rad) > config.rotation_threshold_rad
        answered = sorted(s.reports)
        for center, members in associate(s.reports, config.association_gate_px):
            rows.append(vote_row(members, answered, methods, config, rotating))
            truth.append(1.0 if _truth_dynamic(s.frame, center, config.association_gate_px)
                         else 0.0)
    width = 2 * len(methods)
    return (np.array(rows).reshape(-1, width), np.array(truth))


def _loss(theta: np.ndarray, X: np.ndarray, y: np.ndarray, l2: float
          ) -> tuple[float, np.ndarray]:
    z = theta[0] + X @ theta[1:]
    # log(1 + e^z) - y z, stably; its gradient is sigmoid(z) - y.
    nll = np.logaddexp(0.0, z) - y * z
    p = 1.0 / (1.0 + np.exp(-z))
    n = len(y)
    grad = np.concatenate([[np.sum(p - y)], X.T @ (p - y)]) / n
    grad[1:] += 2.0 * l2 * theta[1:]
    return float(np.mean(nll) + l2 * np.sum(theta[1:] ** 2)), grad


def _constant_model() -> TrackModel:
    """A track model of log-odds 0 over :data:`TRACK_FEATURES`: where a fit's labels do not
    matter."""
    return TrackModel.constant(TRACK_FEATURES, 0.0)


def fit_config() -> FusionConfig:
    """Fusion's default settings with a constant track model in place of the shipped one:
    what a fit collects and replays does not depend on the model it replaces, so a fit also
    runs when the shipped model no longer matches :data:`TRACK_FEATURES`."""
    return FusionConfig(track_model=_constant_model())


def fit_evidence(samples: Sequence[FitSample], methods: Sequence[str],
                 config: FusionConfig | None = None, l2: float = 1e-4) -> EvidenceFit:
    """The maximum-likelihood table for `methods` on `samples` (see the module docstring)."""
    cfg = config or fit_config()
    X, y = candidate_rows(samples, methods, cfg)
    return fit_table(X, y, methods, cfg, l2)


def fit_table(X: np.ndarray, y: np.ndarray, methods: Sequence[str], config: FusionConfig,
              l2: float = 1e-4) -> EvidenceFit:
    """The rounded maximum-likelihood table on rows `X` (:func:`vote_row`) with truth `y`."""
    if len(y) == 0 or y.min() == y.max():
        raise ValueError(f"fit: need candidates of both labels, got {len(y)} candidates of "
                         f"which {int(y.sum())} dynamic")
    bounds: list[tuple[float | None, float | None]] = [(None, None)]
    for m in methods:
        bounds.append((0.0, None))
        bounds.append((0.0, 0.0) if m in config.dynamic_only else (None, 0.0))
    theta0 = np.zeros(1 + X.shape[1])
    result = minimize(_loss, theta0, args=(X, y, l2), jac=True, method="L-BFGS-B",
                      bounds=bounds, options={"maxiter": 10_000, "gtol": 1e-10,
                                              "ftol": 1e-14})
    theta = np.round(result.x, DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    evidence = {m: (float(theta[1 + 2 * i]), float(theta[2 + 2 * i]))
                for i, m in enumerate(methods)}
    loss, _ = _loss(theta, X, y, 0.0)
    return EvidenceFit(evidence=evidence, bias=float(theta[0]), candidates=len(y),
                       dynamic=int(y.sum()), log_loss=round(loss, 4))


@dataclass(frozen=True)
class TrackFit:
    """The fitted track model and what it was fitted on."""

    model: TrackModel
    updates: int
    """Track updates (rows) fitted on."""
    dynamic: int
    log_loss: float
    """Mean negative log-likelihood of the model on the rows."""


class _FeatureRecorder(Fusion):
    """A real Fusion that keeps (track id, features) of every update of the current sample."""

    def __init__(self, config: FusionConfig) -> None:
        super().__init__(config)
        self.rows: list[tuple[int, np.ndarray]] = []

    def _correct(self, t: _Track, d: _Decision, turn_rad: float) -> np.ndarray:
        features = super()._correct(t, d, turn_rad)
        self.rows.append((t.id, features))
        return features


def track_rows(scenes: Sequence[Sequence[FitSample]], config: FusionConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """(N, len(TRACK_FEATURES)) features and (N,) truth (1 = dynamic) of every track update
    when fusion with `config` runs over each scene of `scenes` in order."""
    rows: list[np.ndarray] = []
    truth: list[float] = []
    for samples in scenes:
        fusion = _FeatureRecorder(config)
        for s in samples:
            fusion.rows.clear()
            fusion.update(s.reports, s.omega_rad, scan=s.scan, pose=s.pose)
            where = {t.id: t.x[:2] for t in fusion._tracks}
            for tid, features in fusion.rows:
                if tid in where:
                    rows.append(features)
                    truth.append(1.0 if _truth_dynamic(s.frame, where[tid],
                                                       config.association_gate_px) else 0.0)
    width = len(TRACK_FEATURES)
    return np.array(rows).reshape(-1, width), np.array(truth)


def fit_track_model(scenes: Sequence[Sequence[FitSample]], evidence: EvidenceFit,
                    config: FusionConfig | None = None) -> TrackFit:
    """The track model fitted on `scenes` (each a scene's samples in order), with fusion
    voting by the fitted `evidence` table (see the module docstring)."""
    X, y = track_rows(scenes, track_fit_config(evidence.evidence, evidence.bias, config))
    return fit_forest(X, y)


def track_fit_config(evidence: Mapping[str, tuple[float, float]], bias: float,
                     config: FusionConfig | None = None) -> FusionConfig:
    """The fusion a track model's rows are recorded with: `config` (default
    :func:`fit_config`) voting by the `evidence` table and `bias` (the fitted ones, or the
    shipped ones), with a constant track model."""
    base = config or fit_config()
    return replace(base, evidence=evidence, evidence_bias=bias, track_model=_constant_model())


def fit_forest(X: np.ndarray, y: np.ndarray, forest: Mapping[str, Any] | None = None
               ) -> TrackFit:
    """The track model (`forest`'s settings, default :data:`FOREST`; on one thread) fitted on
    rows `X` of :data:`TRACK_FEATURES` (:func:`track_rows`) with truth `y` (1 = dynamic)."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from threadpoolctl import threadpool_limits

    if len(y) == 0 or y.min() == y.max():
        raise ValueError(f"fit: need track updates of both labels, got {len(y)} of which "
                         f"{int(y.sum())} dynamic")
    with threadpool_limits(limits=1):
        clf = HistGradientBoostingClassifier(**(FOREST if forest is None else forest)).fit(X, y)
    model = export_forest(clf, TRACK_FEATURES)
    z = model.log_odds_rows(X)
    loss = float(np.mean(np.logaddexp(0.0, z) - y * z))
    return TrackFit(model=model, updates=len(y), dynamic=int(y.sum()), log_loss=round(loss, 4))


def export_forest(clf: Any, features: tuple[str, ...]) -> TrackModel:
    """A fitted binary ``HistGradientBoostingClassifier`` as a :class:`TrackModel` (its trees
    as arrays, leaves pointing to themselves). Reads the estimator's fitted predictors
    (``_predictors``, ``_baseline_prediction``): scikit-learn has no public export of these
    trees; ``tests/eval/test_fit.py`` checks the result against ``decision_function``."""
    trees = [p[0].nodes for p in clf._predictors]
    width = max(len(t) for t in trees)
    shape = (len(trees), width)
    feature = np.zeros(shape, np.int64)
    threshold = np.zeros(shape)
    left = np.tile(np.arange(width), (len(trees), 1))
    right = left.copy()
    value = np.zeros(shape)
    for i, nodes in enumerate(trees):
        n = len(nodes)
        inner = nodes["is_leaf"] == 0
        if (nodes["is_categorical"] != 0).any():
            raise ValueError("export_forest: categorical splits are not supported")
        feature[i, :n] = np.where(inner, nodes["feature_idx"], 0)
        threshold[i, :n] = np.where(inner, nodes["num_threshold"], 0.0)
        left[i, :n] = np.where(inner, nodes["left"], np.arange(n))
        right[i, :n] = np.where(inner, nodes["right"], np.arange(n))
        value[i, :n] = np.where(inner, 0.0, nodes["value"])
    base = float(np.ravel(clf._baseline_prediction)[0])
    return TrackModel(features, base, feature, threshold, left, right, value)
