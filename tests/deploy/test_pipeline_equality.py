"""design §2/§8: ``dynobs eval --pipeline`` (real processes over Zenoh, lockstep) scores exactly
as the in-process runner; plus the recorder's pure parts (truth, clearance, gaps)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from deploy.evaluate import resolve_methods, run_all
from deploy.recorder import (
    TRUTH,
    RunAccumulator,
    clearance_from_truth,
    describe_missing,
)
from deploy.results import FUSED, RunResult, eval_json
from protocol import GroundTruth, ObjectReport, ReportedObject, Track, Tracks, decode, encode
from services.convert import sample_to_truth, truth_frame
from sim.scenario import load_scenario
from sim.simulation import SimSample, Simulation
from tests.deploy.conftest import PLAIN_PIPELINE_PORT, PlainPipeline

PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"
PORT = 7910


def wire_truth(scenario_name: str) -> tuple[list[GroundTruth], list[SimSample]]:
    """Every sample of a paper scenario as the GroundTruth message a subscriber decodes."""
    sim = Simulation(load_scenario(PAPER / f"{scenario_name}.toml"))
    samples: list[SimSample] = []
    truths: list[GroundTruth] = []
    while not sim.done:
        s = sim.step()
        samples.append(s)
        truths.append(decode(encode(sample_to_truth(s, "r1", 0.0)), expected=GroundTruth))
    return truths, samples


def test_truth_over_the_wire_gives_the_in_process_frames_collisions_and_clearance() -> None:
    # fig27 drives straight into both walkers (2 collisions) past polygon walls: both kinds of
    # obstacle, contacts entered and left, negative clearance.
    truths, samples = wire_truth("fig27")
    # One converter for both: the wire's GroundTruth gives the simulator sample's frames.
    assert [truth_frame(t) for t in truths] == [truth_frame(s) for s in samples]
    got = clearance_from_truth((t.robot_pose for t in truths), (t.objects for t in truths),
                               load_scenario(PAPER / "fig27.toml").robot.radius)
    assert got.collisions == samples[-1].collisions == 2
    assert got.min_clearance_px == min(s.clearance_px for s in samples)  # exact, not approx
    assert got.min_clearance_px < 0


def test_clearance_of_an_empty_world_and_bad_radius() -> None:
    assert clearance_from_truth([(0.0, 0.0, 0.0)], [()], 5.0).min_clearance_px == math.inf
    with pytest.raises(ValueError, match="robot_radius_px"):
        clearance_from_truth([], [], -1.0)


def _report(seq: int, x: float) -> ObjectReport:
    return ObjectReport(robot="r1", seq=seq, stamp=0.0, method="a", compute_ms=1.5,
                        objects=(ReportedObject(center=(x, 0.0), label="dynamic",
                                                confidence=0.9),))


def test_accumulator_aligns_by_seq_and_names_what_is_missing() -> None:
    truths, _ = wire_truth("fig7")
    acc = RunAccumulator("fig7", 3, ("a", FUSED), robot_radius_px=5.0)
    for t in reversed(truths[:3]):  # arrival order must not matter
        acc.add_truth(t)
    acc.add_truth(truths[0])  # a duplicate: the first copy is kept
    acc.add_truth(truths[5])  # outside the run's 3 samples
    acc.add_report("a", _report(2, 7.0))
    acc.add_report("a", _report(0, 1.0))
    acc.add_report("a", _report(0, 99.0))  # duplicate, ignored
    acc.add_report("zzz", _report(1, 1.0))  # not an expected method
    track = Track(id=4, label="dynamic", confidence=0.75, votes={"a": "dynamic"},
                  position=(3.0, 4.0), velocity=(0.0, 0.0),
                  covariance=((1.0, 0.0, 0.0, 0.0),) * 4, state="confirmed")
    for seq in range(3):
        acc.add_tracks(Tracks(robot="r1", seq=seq, stamp=0.0, methods=("a",), tracks=(track,)))
    assert (acc.duplicates, acc.unexpected) == (2, 2)
    assert acc.missing() == {"a": [1]} and not acc.complete

    r = acc.result()
    assert [f.seq for f in r.frames] == [0, 1, 2]
    assert r.methods == ("a", FUSED)
    assert [[d.center for d in ds] for ds in r.detections["a"]] == [[(1.0, 0.0)], [], [(7.0, 0.0)]]
    assert r.compute_ms["a"][0] == 1.5 and math.isnan(r.compute_ms["a"][1])
    fused = r.detections[FUSED][1][0]
    assert (fused.center, fused.label, fused.confidence, fused.track) == (
        (3.0, 4.0), "dynamic", 0.75, 4)
    assert "a: 1 samples missing (1)" in describe_missing(acc.missing())


def test_accumulator_leaves_out_samples_without_truth() -> None:
    truths, _ = wire_truth("fig7")
    acc = RunAccumulator("fig7", 3, ("a",), robot_radius_px=5.0)
    acc.add_truth(truths[0])
    acc.add_truth(truths[2])
    for seq in range(3):
        acc.add_report("a", _report(seq, float(seq)))
    assert acc.missing() == {TRUTH: [1]}
    r = acc.result()
    assert [f.seq for f in r.frames] == [0, 2]
    assert [d[0].center[0] for d in r.detections["a"]] == [0.0, 2.0]


def test_accumulator_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="samples"):
        RunAccumulator("x", -1, ("a",), 5.0)
    with pytest.raises(ValueError, match="methods"):
        RunAccumulator("x", 1, ("a", "a"), 5.0)
    with pytest.raises(ValueError, match="robot_radius_px"):
        RunAccumulator("x", 1, ("a",), math.nan)


def _reports(result: RunResult, method: str) -> list[list[tuple[tuple[float, float], str]]]:
    return [[(p.center, p.label) for p in sample] for sample in result.reports(method)]


def test_pipeline_metrics_equal_in_process_metrics(plain_pipeline: PlainPipeline) -> None:
    """fig7 (two static walls, creeping forward) and fig19 (two walkers, three statics).

    The pipeline runs are tests/deploy/conftest.py's (run_pipeline of both scenarios on this
    file's PORT, shared with test_secure_pipeline)."""
    warnings: list[str] = []
    methods = resolve_methods(None, warnings.append)
    assert len(methods.classifiers) >= 4, warnings  # the paper's four at least
    assert methods.fusion is not None, warnings
    scenarios = [load_scenario(PAPER / "fig7.toml"), load_scenario(PAPER / "fig19.toml")]

    assert PLAIN_PIPELINE_PORT == PORT
    runs = [plain_pipeline.runs[s.name] for s in scenarios]
    for run in runs:
        assert run.ok, (run.code, run.missing, plain_pipeline.log[-6000:])
    piped = [run.result for run in runs if run.result is not None]
    local = run_all(scenarios, methods, show_progress=False)

    names = methods.names
    for p, q in zip(piped, local, strict=True):
        assert p.methods == q.methods == tuple(names)
        assert p.frames == q.frames
        for m in names:
            assert _reports(p, m) == _reports(q, m), (p.scenario, m)
        # The reference rows come from the same segments (features/objects on the wire).
        assert p.segment_centers == q.segment_centers and p.references == q.references
        assert p.references == ("all-dynamic", "oracle")
        assert p.score() == q.score(), p.scenario
        assert p.tracking() == q.tracking(), p.scenario
        assert (p.collisions, p.min_clearance_px) == (q.collisions, q.min_clearance_px)
    assert eval_json(piped, names) == eval_json(local, names)
    # Not vacuous: fig19's walkers are detected by someone, and fusion reported objects.
    assert any(local[1].score()[m].overall.tp > 0 for m in names)
    assert any(len(d) for d in local[1].detections[FUSED])



def test_eval_pipeline_command_writes_the_in_process_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The CLI path, without fusion (so fusion's exclusion is covered too)."""
    from deploy.evaluate import main

    scenario = str(PAPER / "fig7.toml")
    piped, local = tmp_path / "pipeline.json", tmp_path / "local.json"
    code = main(["--pipeline", "--listen", f"tcp/127.0.0.1:{PORT + 1}", "--methods", "kf",
                 "--scenario", scenario, "--json", str(piped)])
    out = capsys.readouterr()
    assert code == 0, out.err[-4000:]
    assert "fused" not in out.out and out.out.startswith("method "), out.out  # table only
    assert "fusion |" not in out.err  # no fusion process ran
    assert main(["--methods", "kf", "--scenario", scenario, "--json", str(local)]) == 0
    assert piped.read_bytes() == local.read_bytes()
