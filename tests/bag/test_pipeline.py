"""``dynobs run --bag`` (issue #11, Done when): every service starts on a recording, exits 0,
two lockstep runs give identical eval JSON, and the same counts as ``dynobs eval --bag`` in
process (one set of converters, deploy/bag_eval.py; one set of bag settings,
deploy/bag_fusion.py). A slice of positive_1 keeps it short."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.bag_eval import (
    eval_doc,
    load_labels,
    make_fusion,
    run_from_recording,
    run_inprocess,
    score_run,
)
from deploy.bag_fusion import make_classifier
from deploy.launcher import execute
from deploy.run_plan import RunOptions
from services.bag.source import BagConfig, load_bag

PORT = 7950
METHODS = ["sta", "mba", "cba1", "cba2", "kf"]
SLICE = (140, 162)
"""22 scans of positive_1 in which the person walks through the labelled box."""


def _run(config: BagConfig, record: Path) -> int:
    opts = RunOptions(bag=config, methods=METHODS, record=record, score=False,
                      listen=f"tcp/127.0.0.1:{PORT}", status_interval_s=5.0)
    return execute(opts).code


def test_two_pipeline_runs_give_identical_eval_json_and_the_in_process_counts(
        tmp_path: Path, positive_1: Path, positive_1_labels: Path) -> None:
    config = BagConfig(path=positive_1, start=SLICE[0], stop=SLICE[1])
    playback = load_bag(config)
    labels, _ = load_labels(positive_1_labels, playback)
    assert len(labels) > 10
    docs = []
    for k in range(2):
        record = tmp_path / f"run{k}.mcap"
        assert _run(config, record) == 0
        run = run_from_recording(record, playback)
        assert set(run.methods) == {*METHODS, "fused"}
        docs.append(json.dumps(eval_doc(playback, positive_1_labels,
                                        score_run(run, playback, labels), 0, None)))
    assert docs[0] == docs[1]
    local = run_inprocess(playback, [make_classifier(m, playback) for m in METHODS],
                          make_fusion(playback))
    assert json.dumps(eval_doc(playback, positive_1_labels, score_run(local, playback, labels),
                               0, None)) == docs[0]
