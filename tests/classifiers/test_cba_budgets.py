"""Issue #16 item 2: CBA's cost is bounded by the points it is given, never by a time span.

A window over the point budget is refused before any clustering (the probe's 50,000 points
cost 40 s and 5.6 GB offline), the CBA-I walk gives up beyond its cluster budget, and a window
whose samples lie 10**9 apart costs what a near one costs
(decision: docs/decisions/message-budgets.md).
"""

from __future__ import annotations

import tracemalloc
from typing import Any

import pytest

from services.classifiers.base import InputOverBudget
from services.classifiers.cba.classifier import (
    Cba1Classifier,
    Cba2Classifier,
    cba1_analyse,
    cba2_analyse,
)
from services.types import PoseEstimate
from tests.protocol import hostile

pytestmark = pytest.mark.timeout(120)

POSE = PoseEstimate(x=500.0, y=500.0, theta_rad=0.0, v=1.0, omega_rad=0.0)



@pytest.mark.parametrize("analyse", [cba1_analyse, cba2_analyse], ids=["cba1", "cba2"])
def test_cba_refuses_a_window_over_its_point_budget_before_any_clustering(analyse: Any) -> None:
    rows = hostile.window_rows(50_000, seq=10)  # offline: 40 s and 5.6 GB before
    tracemalloc.start()
    try:
        with pytest.raises(InputOverBudget, match="50000 points exceeds its budget of 7200"):
            analyse(rows, POSE)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * rows.nbytes


def test_cba1_walk_gives_up_beyond_its_cluster_budget() -> None:
    rows = hostile.window_rows(4000, seq=10)  # scattered: each point a cluster of its own
    with pytest.raises(InputOverBudget, match="more than 512 clusters"):
        cba1_analyse(rows, POSE)


def test_the_classifiers_expose_their_point_budget() -> None:
    assert Cba1Classifier().points_budget() == 7200
    assert Cba2Classifier().points_budget() == 7200


@pytest.mark.parametrize("analyse", [cba1_analyse, cba2_analyse], ids=["cba1", "cba2"])
def test_cba_memory_does_not_grow_with_the_windows_time_span(analyse: Any) -> None:
    # Before, a window spanning 10**9 samples allocated 8 GB in one bincount (issue #16).
    near, far = hostile.time_span_rows(10, span=4), hostile.time_span_rows(10, span=10**9)
    tracemalloc.start()
    try:
        analyse(near, POSE)
        near_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        reports = analyse(far, POSE)
        far_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert reports  # the blobs are still found
    assert far_peak < 4 * max(near_peak, 1 << 20)
