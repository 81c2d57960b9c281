"""Runs that several deploy test files assert on, made once per session."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import pytest

from deploy.evaluate import PipelineRun, resolve_methods, run_pipeline
from sim.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"
PLAIN_PIPELINE_PORT = 7910
"""tests/deploy/test_pipeline_equality.py's port (its test_pipeline_metrics_equal_...)."""


@dataclass(frozen=True)
class PlainPipeline:
    runs: dict[str, PipelineRun]
    """By scenario name: fig7 and fig19."""
    log: str


@pytest.fixture(scope="session")
def plain_pipeline() -> PlainPipeline:
    """``run_pipeline`` (lockstep, real processes, no --secure) of fig7 and fig19 with the
    default methods: the runs test_pipeline_equality compares with the in-process runner and
    test_secure_pipeline compares the secured fig19 run with. Each scenario is its own
    launcher run; both tests made exactly this fig19 run (same methods and options)."""
    methods = resolve_methods(None, lambda _text: None)
    scenarios = [load_scenario(PAPER / "fig7.toml"), load_scenario(PAPER / "fig19.toml")]
    log = io.StringIO()
    runs = run_pipeline(scenarios, methods, listen=f"tcp/127.0.0.1:{PLAIN_PIPELINE_PORT}",
                        log=log, start_timeout_s=90.0, await_timeout_s=20.0)
    return PlainPipeline({run.scenario: run for run in runs}, log.getvalue())


FIG3B = "sim/scenarios/paper/fig3b.toml"
FIG3B_SAMPLES = 17
RECORDED_RUN_PORT = 27530
"""tests/deploy/test_render.py's port (its module-scoped recording, now this one)."""


@dataclass(frozen=True)
class RecordedRun:
    path: Path
    log: str


@pytest.fixture(scope="session")
def fig3b_recording(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    """A real ``dynobs run fig3b --record FILE`` (default methods, lockstep, scored): what
    test_render draws and test_record checks the recording of (every sample of every stage).
    Both tests read it only."""
    from tests.transport.helpers import endpoint, output, process

    path = tmp_path_factory.mktemp("rec") / "fig3b.mcap"
    with process(["-m", "deploy", "run", FIG3B, "--record", str(path), "--listen",
                  endpoint(RECORDED_RUN_PORT)]) as proc:
        log = output(proc, 240.0)
    assert proc.returncode == 0, log
    assert path.is_file(), log
    return RecordedRun(path, log)
