"""The leg_tracker recordings (../shared/data/leg_tracker beside the repository): a test that
needs them fails, never skips, when they are missing."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "leg_tracker"


def data_file(name: str) -> Path:
    path = DATA / name
    assert path.exists(), f"test data missing: {path} (../shared/data/leg_tracker, see its README)"
    return path


@pytest.fixture
def positive_1() -> Path:
    return data_file("positive_1.bag")


@pytest.fixture
def positive_1_labels() -> Path:
    return data_file("positive_1_labels.bag")


@pytest.fixture
def negative_2() -> Path:
    return data_file("negative_2.bag")


@pytest.fixture
def demo() -> Path:
    return data_file("demo_stationary_simple_environment.bag")
