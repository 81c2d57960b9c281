"""An over-budget window never stalls the pipeline (review of issue #16's budgets).

A real ``services.classifiers.node`` process (cba2, ``--set max_points=50``) fed windows of
100 points must answer every such seq with an EMPTY report (a lockstep source waits for one
per seq) and count ``over_budget``; the in-process runs score such a sample as seeing nothing
instead of stopping. Ports 29000-29004 are this file's.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest

from protocol import PointWindow, decode, encode, keys
from services.classifiers.base import classify_within_budget, count_points
from services.classifiers.cba.classifier import (
    MAX_POINTS,
    Cba1Classifier,
    Cba1Config,
    Cba2Classifier,
)
from services.classifiers.node import SwapRequest, build_classifier
from services.convert import estimate_to_pose, observation
from services.types import PoseEstimate
from tests.protocol import hostile
from tests.transport.helpers import endpoint, process, router, wait_until
from transport.session import alive_services

pytestmark = pytest.mark.timeout(120)

PORT = 29000
POSE = PoseEstimate(x=500.0, y=500.0, theta_rad=0.0, v=1.0, omega_rad=0.0)


def test_the_default_budget_takes_a_1440_beam_lasers_window() -> None:
    assert MAX_POINTS == 1440 * 5
    assert Cba1Classifier().points_budget() == Cba2Classifier().points_budget() == MAX_POINTS


def test_the_budget_is_a_parameter() -> None:
    c = build_classifier(SwapRequest("cba2", None), "cba2", ["max_points=50"])
    assert c.points_budget() == 50
    with pytest.raises(ValueError, match="max_points"):
        build_classifier(SwapRequest("cba1", None), "cba1", ["max_points=0"])


def test_node_and_classifier_count_the_same_rows() -> None:
    rows = hostile.window_rows(60, seq=4)
    rows[:15, 0] = np.nan  # 45 finite rows: within a budget of 50 for both
    assert count_points(rows) == 45
    cba = Cba1Classifier(Cba1Config(max_points=45))
    values = {"points": rows, "pose": POSE}
    assert classify_within_budget(cba, observation(4, cba.inputs, values)) is not None
    cba = Cba1Classifier(Cba1Config(max_points=44))
    assert classify_within_budget(cba, observation(4, cba.inputs, values)) is None


def test_an_over_budget_window_gets_an_empty_report_for_its_seq() -> None:
    reports: dict[int, int] = {}
    lock = threading.Lock()

    def on_report(sample: Any) -> None:
        msg = decode(sample.payload.to_bytes())
        with lock:
            reports[msg.seq] = len(msg.objects)

    with router(PORT) as session, process(
            ["-m", "services.classifiers.node", "--method", "cba2", "--set", "max_points=50",
             "--connect", endpoint(PORT), "--log-level", "WARNING"]) as proc:
        session.declare_subscriber(keys.perception("cba2"), on_report)
        assert wait_until(lambda: "cba2" in alive_services(session), 30.0), proc.poll()
        sent: list[int] = []
        for seq in range(40):
            rows = hostile.window_rows(100, seq=seq)
            session.put(keys.pose(), encode(estimate_to_pose(POSE, "r1", seq, float(seq))))
            session.put(keys.points(), encode(
                PointWindow(robot="r1", seq=seq, stamp=float(seq), points=rows)))
            sent.append(seq)
            time.sleep(0.05)
            with lock:
                if len(reports) >= 10:
                    break

        def heard() -> bool:
            with lock:
                return len(reports) >= 10 and max(reports) == sent[-1]

        assert wait_until(heard, 30.0), reports
        with lock:
            first = min(reports)
            assert sorted(reports) == list(range(first, sent[-1] + 1))  # every seq answered
            assert set(reports.values()) == {0}  # ... with nothing in it
