"""``dynobs fit fusion-parked`` (deploy/fit_parked.py) reproduces the shipped parked-laser
evidence table, its shipped reports are what the classifiers report, and positive_2 stays
held out (issue #11; docs/decisions/bag-evidence-table.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from deploy import cli
from deploy.bag_fusion import PARKED_EVIDENCE_FILE, fusion_settings
from deploy.fit_parked import REPORTS_FILE, ReportLog, collect
from services.bag.source import BagConfig, load_bag
from services.fusion.core import load_evidence
from tests.bag.conftest import data_file

FIRST_SCANS = 30
"""Scans of the fresh classifier run checked against the shipped reports (all 400 take over
a minute; every classifier is causal, so the first scans of a shorter playback are the same)."""


def test_the_fit_from_the_shipped_reports_is_the_shipped_table(
        positive_1: Path, positive_1_labels: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "table.toml"
    assert cli.main(["fit", "fusion-parked", "--bag", str(positive_1), "--labels",
                     str(positive_1_labels), "--from-reports", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == PARKED_EVIDENCE_FILE.read_text(encoding="utf-8")
    assert "do not edit by hand" in capsys.readouterr().out


def test_the_shipped_reports_are_what_every_classifier_reports(positive_1: Path) -> None:
    shipped = ReportLog.read(REPORTS_FILE)
    seqs = [q for q in shipped.reports["kf"] if q < FIRST_SCANS]
    assert len(seqs) >= 10  # labelled scans among the first ones
    fresh = collect(load_bag(BagConfig(path=positive_1, stop=FIRST_SCANS)), seqs,
                    shipped.methods)
    assert fresh.poses == shipped.poses[:FIRST_SCANS]
    for method in shipped.methods:
        assert fresh.reports[method] == {q: shipped.reports[method][q] for q in seqs}, method
    assert any(fresh.reports["cba1"].values())  # CBA has had full windows


def test_the_held_out_recording_is_refused(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    out = tmp_path / "table.toml"
    assert cli.main(["fit", "fusion-parked", "--bag", str(data_file("positive_2.bag")),
                     "--out", str(out)]) == 2
    assert "positive_2 is held out" in capsys.readouterr().err
    assert not out.exists()


def test_a_broken_reports_file_is_an_error_naming_it(positive_1: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "reports.json.gz"
    broken.write_bytes(b"not gzip")
    assert cli.main(["fit", "fusion-parked", "--bag", str(positive_1), "--reports",
                     str(broken), "--from-reports", "--out", str(tmp_path / "t.toml")]) == 2
    err = capsys.readouterr().err
    assert f"{broken}: not a reports file" in err and "Traceback" not in err


def test_parked_bag_runs_fuse_with_the_parked_table_and_moving_ones_with_the_dev_table(
        positive_1: Path, negative_2: Path) -> None:
    table, bias = load_evidence(PARKED_EVIDENCE_FILE)
    parked = fusion_settings(load_bag(BagConfig(path=positive_1, stop=5)))
    assert parked["evidence"] == {m: list(v) for m, v in table.items()}
    assert parked["evidence_bias"] == bias and parked["suppress_duplicates"] is True
    moving = fusion_settings(load_bag(BagConfig(path=negative_2, scan_topic="/right_scan",
                                                odom="scan-matching", stop=5)))
    assert "evidence" not in moving and moving["suppress_duplicates"] is True
