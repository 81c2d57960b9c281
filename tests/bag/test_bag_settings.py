"""The classifiers' settings on bag runs (deploy/bag_fusion.py): both CBAs read leg_tracker's
0.35 deg lasers at every third beam (docs/decisions/cba-laser-beam-stride.md), in process and
as the nodes' ``[params]`` alike; every other method keeps its defaults."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from deploy.bag_fusion import beam_stride, classifier_settings, every_kth_beam, make_classifier
from deploy.bag_run import bag_graph
from deploy.graph import load_graph
from deploy.run_plan import RunOptions
from services.bag.source import BagConfig, load_bag
from services.classifiers import registry


def test_leg_trackers_lasers_are_read_at_every_third_beam_by_both_cbas(
        positive_1: Path, demo: Path) -> None:
    for path in (positive_1, demo):
        playback = load_bag(BagConfig(path=path, stop=3))
        assert beam_stride(playback) == 3
        assert classifier_settings(playback) == {"cba1": {"beam_stride": 3},
                                                 "cba2": {"beam_stride": 3}}
        for m in ("cba1", "cba2"):
            assert make_classifier(m, playback).config.beam_stride == 3  # type: ignore[attr-defined]
        for m in ("sta", "mba", "kf"):
            made, default = make_classifier(m, playback), registry.create(m)
            assert type(made) is type(default)
            assert getattr(made, "config", None) == getattr(default, "config", None)


def test_the_stride_is_the_largest_whole_number_of_beams_within_1_375_deg(
        positive_1: Path) -> None:
    playback = load_bag(BagConfig(path=positive_1, stop=3))
    # The largest stride whose spacing stays within 1.375 deg (a 12 cm leg at 5 m).
    for step_deg, stride in ((15.0, 1), (1.4, 1), (1.0, 1), (0.5, 2), (0.35, 3), (0.25, 5),
                             (0.1, 13)):
        scans = tuple(
            replace(s, scan=replace(s.scan, bearings_rad=np.deg2rad(step_deg) * np.arange(24)))
            for s in playback.scans)
        assert beam_stride(replace(playback, scans=scans)) == stride


def test_the_pipeline_gives_the_cba_nodes_the_same_settings(positive_1: Path) -> None:
    config = BagConfig(path=positive_1, stop=3)
    playback = load_bag(config)
    opts = RunOptions(bag=config, methods=["cba1", "cba2", "sta"], score=False)
    graph = bag_graph(load_graph().expand(opts.methods), opts, playback)
    assert graph.params["cba1"]["beam_stride"] == 3
    assert graph.params["cba2"]["beam_stride"] == 3
    assert "beam_stride" not in graph.params.get("sta", {})


def test_the_run_header_and_the_eval_table_say_how_the_cbas_read_the_laser(
        positive_1: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from deploy.bag_run import prepare_bag

    assert [every_kth_beam(k) for k in (1, 2, 3, 7, 21, 112)] == [
        "every beam", "every second beam", "every third beam", "every 7th beam",
        "every 21st beam", "every 112th beam"]
    config = BagConfig(path=positive_1, stop=3)
    assert not isinstance(prepare_bag(RunOptions(bag=config, methods=["cba2", "sta"],
                                                 score=False)), int)
    assert "; cba2 cluster every third beam" in capsys.readouterr().out
    prepare_bag(RunOptions(bag=config, methods=["sta", "kf"], score=False))
    assert "every third beam" not in capsys.readouterr().out
