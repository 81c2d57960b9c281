"""The ``track`` rule's model: gradient-boosted decision trees over a track's features.

An addition of ours (the paper stops at per-method labels). At each update of a fused track,
:func:`services.fusion.core.track_features` describes it (its votes now and over its life,
how it has moved, how big it looks); this model maps those features to the log-odds that
the track lies on a moving object. It is a sum of small regression trees, fitted by
scikit-learn's ``HistGradientBoostingClassifier`` on dev scenes only (``dynobs fit fusion
--suite dev``, :func:`services.fusion.fit.fit_forest` on the rows of :mod:`deploy.fit_rows`;
decisions: docs/decisions/fusion-track-forest.md, docs/decisions/fusion-fit-rows.md). At run
time nothing but numpy is needed: the trees are arrays, walked all at once, one level per
step.

Tree semantics are scikit-learn's: at an inner node a row goes left when
``features[feature] <= threshold``; the raw prediction is ``base`` plus the leaf value of
every tree. Leaves point to themselves, so every row takes exactly ``depth`` steps.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np

TRACK_MODEL_FILE = Path(__file__).resolve().with_name("track_model.json")
"""The shipped model, written by ``dynobs fit fusion --suite dev`` and read by
:func:`fitted_track_model`."""

_KEYS = ("feature", "threshold", "left", "right", "value")


class TrackModel:
    """A forest of binary regression trees, stored as (trees, nodes) arrays."""

    def __init__(self, features: tuple[str, ...], base: float, feature: np.ndarray,
                 threshold: np.ndarray, left: np.ndarray, right: np.ndarray,
                 value: np.ndarray) -> None:
        arrays = [np.asarray(a) for a in (feature, threshold, left, right, value)]
        shape = arrays[0].shape
        if len(shape) != 2 or shape[1] < 1 or any(a.shape != shape for a in arrays):
            raise ValueError("track model: feature, threshold, left, right and value must be "
                             "(trees, nodes) arrays of one shape")
        self.features = tuple(features)
        self.base = float(base)
        self.feature = arrays[0].astype(np.int64)
        self.threshold = arrays[1].astype(float)
        self.left = arrays[2].astype(np.int64)
        self.right = arrays[3].astype(np.int64)
        self.value = arrays[4].astype(float)
        nodes = shape[1]
        if (self.feature.min(initial=0) < 0 or self.feature.max(initial=0) >= len(features)
                or not all(((a >= 0) & (a < nodes)).all() for a in (self.left, self.right))):
            raise ValueError("track model: a feature or child index is out of range")
        if not (math.isfinite(self.base) and np.isfinite(self.value).all()
                and not np.isnan(self.threshold).any()):
            raise ValueError("track model: base, thresholds and values must be numbers")
        self._trees = np.arange(shape[0])
        self.depth = self._max_depth()
        # The walk's arrays, flat: node (t, n) is t * nodes + n, children likewise.
        offset = (self._trees * nodes)[:, None]
        self._feature = self.feature.ravel()
        self._threshold = self.threshold.ravel()
        self._left = (self.left + offset).ravel()
        self._right = (self.right + offset).ravel()
        self._value = self.value.ravel()
        self._roots = self._trees * nodes

    @classmethod
    def constant(cls, features: tuple[str, ...], log_odds: float) -> TrackModel:
        """A model of one leaf: `log_odds` for every track."""
        one = np.zeros((1, 1))
        return cls(features, log_odds, one, one, one, one, one)

    def _max_depth(self) -> int:
        """Steps from a root to its deepest leaf (a node that points to itself);
        ValueError if a path is longer than there are nodes (a cycle)."""
        depth = 0
        limit = self.feature.shape[1]
        for t in range(len(self._trees)):
            stack = [(0, 0)]
            while stack:
                n, d = stack.pop()
                if d > limit:
                    raise ValueError("track model: a tree has a cycle")
                left, right = int(self.left[t, n]), int(self.right[t, n])
                if left == n and right == n:
                    depth = max(depth, d)
                else:
                    stack += [(left, d + 1), (right, d + 1)]
        return depth

    def log_odds(self, features: np.ndarray) -> float:
        """The model's log-odds that one track (its :data:`features` row) is dynamic."""
        return float(self.log_odds_rows(np.asarray(features, dtype=float)[None, :])[0])

    def log_odds_rows(self, rows: np.ndarray) -> np.ndarray:
        """The log-odds of every row of `rows` ((tracks, features)), all walked at once; each
        row's sum over the trees is the one :meth:`log_odds` gives it."""
        x = np.asarray(rows, dtype=float)
        n, width = x.shape
        trees = len(self._roots)
        flat = x.ravel()
        node = np.tile(self._roots, n)
        row_start = np.repeat(np.arange(n) * width, trees)
        for _ in range(self.depth):
            go_left = (flat.take(row_start + self._feature.take(node))
                       <= self._threshold.take(node))
            node = np.where(go_left, self._left.take(node), self._right.take(node))
        return self.base + self._value.take(node).reshape(n, trees).sum(axis=1)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrackModel):
            return NotImplemented
        return (self.features == other.features and self.base == other.base
                and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _KEYS))

    __hash__ = None  # type: ignore[assignment]

    def to_json(self, header: list[str]) -> str:
        """The model's file text (`header` as comment lines first); floats as Python's
        shortest round-trip repr, so the same fit gives the same bytes."""
        lines = ["{"]
        lines += [f'  "comment": {json.dumps(header)},',
                  f'  "features": {json.dumps(list(self.features))},',
                  f'  "base": {json.dumps(self.base)},']
        for i, k in enumerate(_KEYS):
            rows = ",\n".join("    " + json.dumps(r) for r in getattr(self, k).tolist())
            lines.append(f'  "{k}": [\n{rows}\n  ]' + ("," if i < len(_KEYS) - 1 else ""))
        return "\n".join(lines) + "\n}\n"


def load_track_model(path: Path, features: tuple[str, ...]) -> TrackModel:
    """The model in `path`, for exactly `features`; ValueError naming the file and what is
    wrong if it is broken, or fitted for other features."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict):
            raise TypeError("the file must hold one JSON object")
        if tuple(doc.get("features", ())) != features:
            raise TypeError(f"features must be exactly {list(features)}")
        base = doc["base"]
        if not isinstance(base, int | float):
            raise TypeError("base must be a number")
        arrays = [np.array(doc[k], dtype=float) for k in _KEYS]
        return TrackModel(features, float(base), *arrays)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        detail = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: not a fusion track model: {detail}") from None


@functools.cache
def fitted_track_model(features: tuple[str, ...]) -> TrackModel:
    """The shipped model (:data:`TRACK_MODEL_FILE`), read once per process."""
    return load_track_model(TRACK_MODEL_FILE, features)
