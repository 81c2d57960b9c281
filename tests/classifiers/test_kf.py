"""The kf baseline on plain segments."""

from __future__ import annotations

import numpy as np
import pytest

from services.classifiers.kf import KfClassifier, KfConfig, speed_lower_bound
from services.types import Observation, PoseEstimate, ScanData, Segment

SCAN = ScanData(np.full(24, np.inf), np.zeros(24), 0.17, 100.0, 5.0)


def seg(cx: float, cy: float) -> Segment:
    return Segment((cx, cy), ((cx - 5, cy), (cx + 5, cy)), 0.0, cy, (10, 11))


def obs(t: int, *segments: Segment) -> Observation:
    return Observation(seq=t, scan=SCAN, pose=PoseEstimate(0, 0, 0), segments=segments)


def test_moving_segment_turns_dynamic_and_static_stays_static() -> None:
    kf = KfClassifier()
    rng = np.random.default_rng(1)
    labels = []
    for t in range(12):
        noise = rng.normal(0, 0.5, 2)
        out = kf.classify(obs(t, seg(50 + 4.0 * t + noise[0], 80), seg(-40, 30 + noise[1])))
        labels.append({d.center[1] > 50: d.label for d in out})
    assert labels[0] == {True: "static", False: "static"}  # too few hits to judge
    assert all(lab[True] == "dynamic" for lab in labels[5:])
    assert all(lab[False] == "static" for lab in labels)


def test_track_ids_persist() -> None:
    kf = KfClassifier()
    ids = [kf.classify(obs(t, seg(3.0 * t, 0)))[0].track for t in range(6)]
    assert len(set(ids)) == 1


def test_speed_lower_bound() -> None:
    P = np.diag([1.0, 1.0, 0.25, 0.25])
    assert speed_lower_bound(np.array([0, 0, 3.0, 4.0]), P, 2.0) == pytest.approx(4.0)
    assert speed_lower_bound(np.zeros(4), P, 2.0) == pytest.approx(-1.0)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="speed_threshold"):
        KfConfig(speed_threshold=0)
