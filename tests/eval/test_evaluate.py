"""``dynobs eval``: the design §8 JSON, method selection, errors, determinism, the report."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import pytest

from deploy import evaluate
from deploy.evaluate import MethodSet, resolve_methods, run_all
from deploy.results import RunResult, eval_json
from services.classifiers import registry
from services.types import Detection
from sim.scenario import load_scenario
from sim.scoring import TruthFrame, TruthObject
from tests.eval.test_inprocess import LeftIsMoving, tiny_scenario

PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"
FAST_PAPER = [PAPER / "fig3c.toml", PAPER / "fig3b.toml"]
KEYS = {"tp", "fp", "fn", "tn", "precision", "recall", "f1", "time_to_detect", "missed"}


def cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="dynobs")
    evaluate.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", *argv])
    return int(args.func(args))


def working_classifiers() -> list[str]:
    """Every registered classifier; one that cannot be created fails the test that asks,
    naming it (the built-ins must always build)."""
    names = registry.available()
    for name in names:
        try:
            registry.create(name)
        except Exception as exc:
            pytest.fail(f"classifier {name!r} cannot be created: {type(exc).__name__}: {exc}")
    return names


def hand_result() -> RunResult:
    walker = TruthObject("w", dynamic=True, circle=(0.0, 0.0, 5.0))
    frames = (
        TruthFrame(0, (walker,), frozenset({"w"}), 0.0),
        TruthFrame(1, (walker,), frozenset({"w"}), math.radians(5.0)),
    )
    hit = (Detection((0.0, 6.0), "dynamic", 0.9),)
    ghost = (Detection((90.0, 90.0), "dynamic", 0.9),)
    return RunResult(
        scenario="hand",
        methods=("a",),
        frames=frames,
        detections={"a": (ghost, hit)},
        compute_ms={"a": (0.1, 0.2)},
        collisions=2,
        min_clearance_px=math.inf,
    )


def test_eval_json_shape_and_values() -> None:
    doc = eval_json([hand_result(), hand_result()], ["a"])
    assert set(doc) == {"methods", "references", "scenarios", "summary", "tracking"}
    assert doc["methods"] == ["a"]
    # Hand-made runs have no segments (no reference rows) and "a" is no tracker.
    assert (doc["references"], doc["tracking"]) == ([], {})
    sc = doc["scenarios"][0]
    assert set(sc) == {"name", "collisions", "min_clearance", "metrics", "tracking"}
    assert (sc["name"], sc["collisions"], sc["min_clearance"]) == ("hand", 2, None)
    m = sc["metrics"]["a"]
    assert set(m) == KEYS | {"rotating", "straight"}
    assert set(m["rotating"]) == KEYS and set(m["straight"]) == KEYS
    assert (m["tp"], m["fp"], m["fn"], m["tn"], m["missed"]) == (1, 1, 1, 0, 0)
    assert m["time_to_detect"] == 1.0 and m["precision"] == 0.5
    assert (m["straight"]["fp"], m["straight"]["fn"], m["rotating"]["tp"]) == (1, 1, 1)
    s = doc["summary"]["a"]
    assert (s["tp"], s["fp"], s["fn"]) == (2, 2, 2) and s["time_to_detect"] == 1.0
    json.dumps(doc, allow_nan=False)  # strict JSON: no NaN/Infinity anywhere


def test_run_all_with_a_plugin_classifier_is_deterministic() -> None:
    methods = MethodSet(classifiers={"left": LeftIsMoving})
    docs = [
        json.dumps(eval_json(run_all([tiny_scenario()], methods, show_progress=False), ["left"]))
        for _ in range(2)
    ]
    assert docs[0] == docs[1]
    summary = json.loads(docs[0])["summary"]["left"]
    assert (summary["tp"], summary["fn"], summary["fp"]) == (11, 1, 0)


def test_explicit_unknown_method_is_an_error() -> None:
    with pytest.raises(evaluate.EvalError, match="nosuch"):
        resolve_methods(["nosuch"], warn=print)


def test_default_methods_skip_broken_ones_with_a_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    warnings: list[str] = []
    working = working_classifiers()
    if not working:
        with pytest.raises(evaluate.EvalError, match="no method"):
            resolve_methods(None, warn=warnings.append)
        return
    got = resolve_methods(None, warn=warnings.append)
    assert sorted(got.classifiers) == sorted(working)
    broken = set(registry.available()) - set(working)
    assert len(warnings) == len(broken) + (got.fusion is None)
    assert all("skipping" in w for w in warnings)


def test_bad_scenario_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nsamples = 0\n[robot]\nstart = [0, 0, 0]\ngoal = [1, 1]\n')
    assert cli(["--scenario", str(bad)]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_count_with_scenario_files_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--scenario", str(FAST_PAPER[0]), "--count", "3"]) == 2
    assert "--count" in capsys.readouterr().err


def test_unknown_method_on_command_line_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--scenario", str(FAST_PAPER[0]), "--methods", "nosuch"]) == 2
    assert "nosuch" in capsys.readouterr().err


def test_suite_and_scenario_are_exclusive() -> None:
    with pytest.raises(SystemExit):
        cli(["--suite", "paper", "--scenario", str(FAST_PAPER[0])])


@pytest.fixture(scope="module")
def real_methods() -> list[str]:
    names = working_classifiers()
    assert names, "no classifier is registered (the dynobs.classifiers entry points are missing)"
    return names


def test_cli_json_on_paper_scenarios_is_design_shape_and_deterministic(
    real_methods: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    outs = [tmp_path / "a.json", tmp_path / "b.json"]
    for out in outs:
        assert cli(["--scenario", *map(str, FAST_PAPER), "--json", str(out)]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    doc: dict[str, Any] = json.loads(outs[0].read_text())
    assert set(real_methods) <= set(doc["methods"])
    assert [s["name"] for s in doc["scenarios"]] == [load_scenario(p).name for p in FAST_PAPER]
    for sc in doc["scenarios"]:
        assert isinstance(sc["collisions"], int)
        assert isinstance(sc["min_clearance"], float)
        for method in doc["methods"]:
            metrics = sc["metrics"][method]
            assert set(metrics) == KEYS | {"rotating", "straight"}
            assert metrics["tp"] == metrics["rotating"]["tp"] + metrics["straight"]["tp"]
    assert doc["references"] == ["all-dynamic", "oracle"]
    for method in [*doc["methods"], *doc["references"]]:
        pooled = doc["summary"][method]
        assert set(pooled) == KEYS | {"rotating", "straight"}
        assert pooled["fp"] == sum(sc["metrics"][method]["fp"] for sc in doc["scenarios"])
    tracked = [m for m in ("kf", "fused") if m in doc["methods"]]
    assert tracked and list(doc["tracking"]) == tracked
    for method in tracked:
        pooled = doc["tracking"][method]
        assert pooled["objects"] == sum(sc["tracking"][method]["objects"]
                                        for sc in doc["scenarios"])
        assert pooled["objects"] > 0 and pooled["mota"] is not None
    table = capsys.readouterr().out
    assert all(m in table for m in [*doc["methods"], *doc["references"]])
    assert "2 scenarios" in table and "vel rmse px/smp" in table


def test_cli_explicit_methods_and_report(
    real_methods: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, report = tmp_path / "e.json", tmp_path / "report"
    method = real_methods[0]
    argv = ["--scenario", str(FAST_PAPER[0]), "--methods", method, "--json", str(out),
            "--report", str(report)]
    assert cli(argv) == 0
    assert json.loads(out.read_text())["methods"] == [method]
    for name in ("scores.png", "time_to_detect.png", "compute.png"):
        assert (report / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (report / "report.md").read_text()
    assert f"| {method} |" in md and "scores.png" in md


def test_report_from_hand_results(tmp_path: Path) -> None:
    from deploy.report import write_report

    results = [hand_result()]
    doc = eval_json(results, ["a"])
    written = write_report(tmp_path / "r", doc, results)
    assert [p.name for p in written] == [
        "scores.png", "time_to_detect.png", "compute.png", "report.md"
    ]
    assert all(p.stat().st_size > 0 for p in written)
    md = (tmp_path / "r" / "report.md").read_text()
    # tp fp fn tn, precision recall f1, f1 straight (fp+fn, no tp) and rotating (one tp)
    assert "| a | 1 | 1 | 1 | 0 | 0.50 | 0.50 | 0.50 | 0.00 | 1.00 | 1.0 | 0 | 0.150 |" in md
    assert "| hand | 0.50 | 2 | – |" in md


def test_count_with_fixed_suite_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--suite", "paper", "--count", "3"]) == 2
    assert "count" in capsys.readouterr().err


def test_random_suite_with_count_and_seed(real_methods: list[str], tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    argv = ["--suite", "random", "--count", "1", "--seed", "0", "--methods", real_methods[0],
            "--json", str(out)]
    assert cli(argv) == 0
    names = [s["name"] for s in json.loads(out.read_text())["scenarios"]]
    assert names == ["random-0-000"]
