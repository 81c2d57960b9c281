"""The hostile but well-formed payloads of issue #16's probe (item 2), built with plain msgpack
as an attacker on the same network would: shared by the codec's budget tests and the
pipeline tests (tests/deploy/test_budgets_pipeline.py)."""

from __future__ import annotations

import time
from typing import Any

import msgpack
import numpy as np

MB = 1_000_000


def _header(type_name: str, seq: int, robot: str = "r1") -> dict[str, Any]:
    return {"v": 1, "type": type_name, "robot": robot, "seq": seq, "stamp": time.time()}


def big_features(seq: int = 1, size_bytes: int = 16 * MB) -> bytes:
    """A Features message of about `size_bytes`: objects with 200,000-beam lists (each list
    within the per-array limit; the probe's 16 MB message took 14.5 s to decode)."""
    obj = {"center": [1.0, 2.0], "endpoints": [[0.0, 0.0], [1.0, 1.0]], "slope": 0.0,
           "intercept": 0.0, "beams": list(range(1000, 201_000))}
    n = max(1, size_bytes // len(msgpack.packb(obj)))
    return msgpack.packb({**_header("Features", seq), "objects": [obj] * n})


def big_report(method: str = "madeup", seq: int = 1, size_bytes: int = 16 * MB) -> bytes:
    """The same payload as an ObjectReport from `method` (the probe's froze fusion 16.9 s)."""
    obj = {"center": [1.0, 2.0], "label": "dynamic", "confidence": 0.5,
           "beams": list(range(1000, 201_000))}
    n = max(1, size_bytes // len(msgpack.packb(obj)))
    return msgpack.packb({**_header("ObjectReport", seq), "method": method,
                          "objects": [obj] * n, "compute_ms": 1.0})


def many_element_features(seq: int = 1) -> bytes:
    """Small (~0.45 MB) but 450,027 array elements: three objects of 150,000 one-byte beams."""
    obj = {"center": [1.0, 2.0], "endpoints": [[0.0, 0.0], [1.0, 1.0]], "slope": 0.0,
           "intercept": 0.0, "beams": [7] * 150_000}
    return msgpack.packb({**_header("Features", seq), "objects": [obj] * 3})


def window_rows(n: int, seq: int, beams: int = 24, span: int = 5) -> np.ndarray:
    """`n` rows ``[x, y, t, beam]`` scattered over 1000 x 1000 px (CBA's worst case: every
    point far from the others), t in the `span` samples up to `seq`."""
    rng = np.random.default_rng(n)
    return np.column_stack([
        rng.uniform(0.0, 1000.0, n), rng.uniform(0.0, 1000.0, n),
        (seq - rng.integers(0, span, n)).astype(float),
        rng.integers(0, beams, n).astype(float)])


def window(rows: np.ndarray, seq: int) -> bytes:
    return msgpack.packb({**_header("PointWindow", seq), "points": rows.tolist(),
                          "window": 5})


def big_window(n: int = 20_000, seq: int = 1, beams: int = 24) -> bytes:
    """The probe's PointWindow: 20,000 points are 0.74 MB (froze cba1 and cba2 for 8.7 s)."""
    return window(window_rows(n, seq, beams), seq)


def time_span_rows(seq: int, span: int = 10**9) -> np.ndarray:
    """A few tight blobs seen in two samples `span` apart: before, CBA's bincount over the
    window's time span allocated 8 bytes per sample of it (8 GB for 10**9)."""
    rows = []
    for k, (x, y) in enumerate(((100.0, 100.0), (300.0, 120.0), (180.0, 300.0))):
        for t in (seq - span, seq - span, seq, seq):
            for b in range(3):
                rows.append([x + 1.5 * b + 0.3 * (t == seq), y + 0.7 * b, float(t),
                             float(3 * k + b)])
    return np.asarray(rows)
