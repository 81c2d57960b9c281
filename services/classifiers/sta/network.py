"""The RPROP network of STA (paper §2.1, Figs. 2 and 6).

Inputs are the robot's average velocity ``v_r`` and the VOC ``[y1, y2]``; the output is
P(dynamic). The paper shows a small feed-forward net trained by resilient propagation
(Riedmiller & Braun's RPROP, ref. 13) without giving its size: here one hidden layer of
``hidden_units`` tanh units and a sigmoid output, trained full-batch with
:class:`torch.optim.Rprop` on the binary cross-entropy (the paper's "error" of Fig. 6 is not
specified; cross-entropy makes the output a probability, which the report needs as a
confidence).

Training runs in torch (:mod:`.fit`, imported only by ``dynobs train sta``); this module and
the hot path are numpy only: :class:`NumpyNet`, the same weights exported to numpy (a 3-8-1
forward pass per sensor costs far less in numpy than a torch call's overhead), so no service
imports torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
"""Version of the weights file layout written by :meth:`NumpyNet.save`."""


@dataclass(frozen=True)
class NetworkConfig:
    """Shape and training schedule of the RPROP network (§2.1; sizes are this project's)."""

    hidden_units: int = 10
    """tanh units in the single hidden layer (Fig. 2 shows a small MLP of unstated size;
    decision: docs/decisions/sta-hidden-units.md)."""
    epochs: int = 3000
    """Full-batch RPROP iterations; the error curve (Fig. 6) is flat well before this."""
    seed: int = 0
    """Seed of the weight initialisation (training is deterministic given data and seed)."""
    max_count: int = 20
    """VOC counts are clipped to this before the network: a static approach at the paper's
    slowest 2 px/sample spends at most ~15 samples in a 28.8 px band, so a longer count only
    says "not approaching at robot speed", which 20 says as well."""
    lr: float = 0.01
    """RPROP initial step size (torch's default; RPROP adapts it per weight)."""

    def __post_init__(self) -> None:
        if self.hidden_units < 1:
            raise ValueError(f"hidden_units must be >= 1, got {self.hidden_units}")
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.max_count < 1:
            raise ValueError(f"max_count must be >= 1, got {self.max_count}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


class WeightsError(ValueError):
    """A weights file is missing or unusable; the message names the path and the problem."""


def network_inputs(v_r: np.ndarray, voc: np.ndarray, max_count: int) -> np.ndarray:
    """(N, 3) raw inputs [v_r, y1, y2] with the counts clipped to `max_count`."""
    v = np.asarray(v_r, dtype=float).reshape(-1)
    y = np.minimum(np.asarray(voc, dtype=float).reshape(-1, 2), max_count)
    if v.shape[0] == 1 and y.shape[0] > 1:
        v = np.full(y.shape[0], v[0])
    return np.column_stack([v, y])


@dataclass(frozen=True)
class NumpyNet:
    """The trained network as numpy arrays: what the classifier runs and what ships."""

    w1: np.ndarray
    """(3, H) input-to-hidden weights."""
    b1: np.ndarray
    """(H,) hidden biases."""
    w2: np.ndarray
    """(H,) hidden-to-output weights."""
    b2: float
    """Output bias."""
    input_mean: np.ndarray
    """(3,) subtracted from [v_r, y1, y2] (training-set mean)."""
    input_scale: np.ndarray
    """(3,) the centred inputs are divided by this (training-set standard deviation)."""
    max_count: int
    """VOC counts are clipped to this first (NetworkConfig.max_count at training)."""
    meta: str = "{}"
    """JSON: seed, training settings, data-set summary; informative, not used to predict."""

    def probability(self, v_r: np.ndarray | float, voc: np.ndarray) -> np.ndarray:
        """P(dynamic) for each VOC row, at a shared or per-row robot velocity (px/sample)."""
        x = network_inputs(np.asarray(v_r), voc, self.max_count)
        h = np.tanh(((x - self.input_mean) / self.input_scale) @ self.w1 + self.b1)
        z = h @ self.w2 + self.b2
        return np.asarray(1.0 / (1.0 + np.exp(-z)))

    def save(self, path: Path) -> None:
        """Write an ``.npz`` with the arrays, the normalisation and the format version."""
        np.savez(
            path,
            format_version=np.int64(FORMAT_VERSION),
            w1=self.w1, b1=self.b1, w2=self.w2, b2=np.float64(self.b2),
            input_mean=self.input_mean, input_scale=self.input_scale,
            max_count=np.int64(self.max_count), meta=np.str_(self.meta),
        )

    @classmethod
    def load(cls, path: Path) -> NumpyNet:
        """Read a file written by :meth:`save`; :class:`WeightsError` on any problem."""
        path = Path(path)
        if not path.is_file():
            raise WeightsError(f"{path}: STA weights file not found (run `dynobs train sta`)")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception as exc:  # np.load raises several unrelated types on garbage
            raise WeightsError(f"{path}: not a readable .npz weights file ({exc})") from exc
        required = ("format_version", "w1", "b1", "w2", "b2", "input_mean", "input_scale",
                    "max_count")
        missing = [k for k in required if k not in arrays]
        if missing:
            raise WeightsError(f"{path}: missing arrays {', '.join(missing)}")
        version = int(arrays["format_version"])
        if version != FORMAT_VERSION:
            raise WeightsError(
                f"{path}: format_version {version}, this code reads {FORMAT_VERSION}"
            )
        w1 = np.asarray(arrays["w1"], dtype=float)
        if w1.ndim != 2 or w1.shape[0] != 3:
            raise WeightsError(f"{path}: w1 must have shape (3, H), got {w1.shape}")
        h = w1.shape[1]
        shapes = {"b1": (h,), "w2": (h,), "b2": (), "input_mean": (3,), "input_scale": (3,)}
        for key, shape in shapes.items():
            if arrays[key].shape != shape:
                raise WeightsError(f"{path}: {key} must have shape {shape}, got "
                                   f"{arrays[key].shape}")
        for key in ("w1", *shapes):
            if not np.all(np.isfinite(arrays[key])):
                raise WeightsError(f"{path}: {key} holds non-finite values")
        if not np.all(arrays["input_scale"] > 0):
            raise WeightsError(f"{path}: input_scale must be > 0")
        if int(arrays["max_count"]) < 1:
            raise WeightsError(f"{path}: max_count must be >= 1")
        return cls(
            w1=w1,
            b1=np.asarray(arrays["b1"], dtype=float),
            w2=np.asarray(arrays["w2"], dtype=float),
            b2=float(arrays["b2"]),
            input_mean=np.asarray(arrays["input_mean"], dtype=float),
            input_scale=np.asarray(arrays["input_scale"], dtype=float),
            max_count=int(arrays["max_count"]),
            meta=str(arrays["meta"]) if "meta" in arrays else "{}",
        )


@dataclass(frozen=True)
class TrainResult:
    net: NumpyNet
    error_curve: np.ndarray
    """Training-set cross-entropy after each epoch (the paper's Fig. 6)."""
