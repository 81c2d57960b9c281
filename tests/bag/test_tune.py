"""The sweep behind fusion's bag settings (deploy/bag_tune.py) reruns, on a slice of
positive_1 (the tuned recording), and covers the chosen defaults."""

from __future__ import annotations

from pathlib import Path

from deploy.bag_fusion import DEFAULT_RULE
from deploy.bag_tune import sweep
from services.background import BackgroundConfig


def test_sweep_reruns_and_holds_the_chosen_setting(positive_1: Path,
                                                   positive_1_labels: Path) -> None:
    rows = sweep(positive_1, positive_1_labels, ["sta", "kf"], 114, 150)
    chosen = [r for r in rows if r["rule"] == DEFAULT_RULE and r["background"]
              and r["min_fraction"] == BackgroundConfig.min_fraction
              and r["min_count"] == BackgroundConfig.min_count]
    # Bag runs' setting (suppression off) and the same with suppression on.
    assert sorted(r["suppress_duplicates"] for r in chosen) == [False, True]
    assert all(r["frames"] > 20 for r in chosen)
    off = [r for r in rows if r["rule"] == "any" and not r["background"]][0]
    on = [r for r in rows if r["rule"] == "any" and r["background"]
          and r["min_fraction"] == BackgroundConfig.min_fraction
          and r["min_count"] == BackgroundConfig.min_count
          and not r["suppress_duplicates"]][0]
    assert on["fa_per_frame"] < off["fa_per_frame"]   # the background model's whole point
