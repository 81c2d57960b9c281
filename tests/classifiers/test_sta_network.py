"""The RPROP network (paper §2.1, Fig. 2): shipped weights, determinism, weights file, CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from services.classifiers.sta import DEFAULT_WEIGHTS, NumpyNet, StaClassifier, WeightsError
from services.classifiers.sta.dataset import DatasetConfig
from services.classifiers.sta.fit import torch_probability
from services.classifiers.sta.network import NetworkConfig
from services.classifiers.sta.train import (
    PAPER_EXAMPLES,
    add_parser,
    add_train_parser,
    grid_decisions,
    paper_example_failures,
    train,
)


@pytest.fixture(scope="module")
def shipped() -> NumpyNet:
    return NumpyNet.load(DEFAULT_WEIGHTS)


@pytest.mark.parametrize(("v", "y1", "y2", "tag"), PAPER_EXAMPLES)
def test_paper_examples_hold_with_shipped_weights(shipped: NumpyNet, v: float, y1: int,
                                                  y2: int, tag: int) -> None:
    p = float(shipped.probability(v, np.array([[y1, y2]]))[0])
    assert (p >= 0.5) == bool(tag), p


def test_shipped_weights_reproduce_their_recorded_grid(shipped: NumpyNet) -> None:
    # Full retraining takes ~45 s, over this suite's budget; the shipped file records the
    # decisions its training run made on the grid, and the reduced retrain below checks that
    # training itself is deterministic.
    recorded = json.loads(shipped.meta)["grid_decisions"]
    assert grid_decisions(shipped) == recorded
    assert 0 < recorded.count("1") < len(recorded)


def test_retraining_with_the_same_seed_gives_the_same_decisions() -> None:
    small = DatasetConfig(episodes=60)
    net = NetworkConfig(seed=3, epochs=100)
    a = train(seed=3, dataset=small, network=net)
    b = train(seed=3, dataset=small, network=net)
    assert grid_decisions(a.result.net) == grid_decisions(b.result.net)
    assert np.array_equal(a.result.net.w1, b.result.net.w1)
    assert np.array_equal(a.result.error_curve, b.result.error_curve)
    # RPROP drives the error down (the decay of Fig. 6)
    assert a.result.error_curve[-1] < 0.7 * a.result.error_curve[0]
    c = train(seed=4, dataset=small, network=NetworkConfig(seed=4, epochs=100))
    assert not np.array_equal(a.result.net.w1, c.result.net.w1)


def test_numpy_inference_matches_torch(shipped: NumpyNet) -> None:
    rng = np.random.default_rng(0)
    v = rng.uniform(2, 5, 200)
    voc = rng.integers(0, 25, (200, 2))
    assert np.allclose(shipped.probability(v, voc), torch_probability(shipped, v, voc),
                       atol=1e-12)


def test_save_load_round_trip(tmp_path: Path, shipped: NumpyNet) -> None:
    path = tmp_path / "w.npz"
    shipped.save(path)
    again = NumpyNet.load(path)
    assert np.array_equal(again.w1, shipped.w1) and again.meta == shipped.meta


def test_missing_weights_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.npz"
    with pytest.raises(WeightsError, match=r"nope\.npz.*not found"):
        StaClassifier(weights=missing)
    sta = StaClassifier()
    with pytest.raises(WeightsError, match="nope.npz"):
        sta.load_weights(missing)


def test_corrupt_weights_are_a_clear_error(tmp_path: Path, shipped: NumpyNet) -> None:
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(WeightsError, match="garbage.npz.*not a readable"):
        NumpyNet.load(garbage)
    partial = tmp_path / "partial.npz"
    np.savez(partial, format_version=np.int64(1), w1=shipped.w1)
    with pytest.raises(WeightsError, match="partial.npz.*missing arrays"):
        NumpyNet.load(partial)
    future = tmp_path / "future.npz"
    shipped.save(future)
    data = dict(np.load(future))
    data["format_version"] = np.int64(99)
    np.savez(future, **data)
    with pytest.raises(WeightsError, match="future.npz.*format_version 99"):
        StaClassifier().load_weights(future)
    bad = tmp_path / "nan.npz"
    data["format_version"] = np.int64(1)
    data["w2"] = np.full_like(data["w2"], np.nan)
    np.savez(bad, **data)
    with pytest.raises(WeightsError, match="w2 holds non-finite"):
        NumpyNet.load(bad)


def _cli() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dynobs")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub.add_parser("train").add_subparsers(dest="what", required=True))
    add_parser(sub)
    return parser


def test_cli_classify_prints_label_and_probability(capsys: pytest.CaptureFixture[str]) -> None:
    args = _cli().parse_args(["sta", "classify", "--velocity", "3.2", "--voc", "9,9"])
    assert args.func(args) == 0
    assert "static" in capsys.readouterr().out
    args = _cli().parse_args(["sta", "classify", "--velocity", "3.2", "--voc", "0,0"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "dynamic" in out and "P(dynamic)" in out


def test_cli_classify_rejects_a_bad_voc_and_reports_missing_weights(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _cli().parse_args(["sta", "classify", "--velocity", "3", "--voc", "1"])
    args = _cli().parse_args(["sta", "classify", "--velocity", "3", "--voc", "1,2",
                              "--weights", str(tmp_path / "x.npz")])
    assert args.func(args) == 2
    assert "x.npz" in capsys.readouterr().err


def test_cli_train_writes_weights_and_report(tmp_path: Path) -> None:
    out = tmp_path / "w.npz"
    args = _cli().parse_args(["train", "sta", "--out", str(out), "--seed", "5",
                              "--episodes", "40", "--epochs", "50"])
    args.func(args)
    assert NumpyNet.load(out).w1.shape[0] == 3
    assert (tmp_path / "w_error_curve.png").stat().st_size > 1000
    report = json.loads((tmp_path / "w_report.json").read_text())
    assert set(report["holdout_confusion"]) == {"tp", "fp", "fn", "tn"}


def test_configs_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="hidden_units"):
        NetworkConfig(hidden_units=0)
    with pytest.raises(ValueError, match="robot_speed_range"):
        DatasetConfig(robot_speed_range=(5.0, 2.0))
    assert paper_example_failures(NumpyNet.load(DEFAULT_WEIGHTS)) == []
