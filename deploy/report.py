"""``dynobs eval --report DIR``: PNG plots and a markdown table of one evaluation.

Files written into DIR:

- ``scores.png``: precision, recall and F1 per method, straight vs rotating side by side (the
  paper's central comparison, §3.2: STA "is however susceptible to rotation", MBA and the
  CBAs are rotation invariant);
- ``time_to_detect.png``: per method, the distribution of samples from an object's first
  observation to its first detection, pooled over all scenarios, with the missed count;
- ``compute.png``: per method, the distribution of per-sample compute time (ms);
- ``report.md``: the summary table (each method, then the ``all-dynamic`` floor and the
  per-segment ``oracle``, design §7), the tracking metrics of ``kf`` and ``fused`` (CLEAR-MOT:
  MOTA, MOTP, ID switches; velocity RMSE) and a per-scenario F1 table, linking the plots.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window, whatever the user's backend is

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deploy.results import RunResult  # noqa: E402
from sim.scoring import Score, pool  # noqa: E402

SPLITS = ("straight", "rotating")
METRICS = ("precision", "recall", "f1")


def write_report(out_dir: Path, doc: Mapping[str, Any], results: Sequence[RunResult]) -> list[Path]:
    """Write the plots and ``report.md`` for eval document `doc` and its `results`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    methods: list[str] = list(doc["methods"])
    pooled: dict[str, Score] = {}
    for m in methods:
        pooled[m] = pool(r.score()[m] for r in results)
    written = [
        plot_scores(out_dir / "scores.png", doc),
        plot_time_to_detect(out_dir / "time_to_detect.png", methods, pooled),
        plot_compute(out_dir / "compute.png", methods, results),
    ]
    md = out_dir / "report.md"
    md.write_text(markdown(doc, results), encoding="utf-8")
    return [*written, md]


def plot_scores(path: Path, doc: Mapping[str, Any]) -> Path:
    """Grouped bars: one panel per metric, per method a straight and a rotating bar."""
    methods = list(doc["methods"])
    x = np.arange(len(methods))
    width = 0.38
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 3.8), sharey=True)
    colors = {"straight": "#4C72B0", "rotating": "#DD8452"}
    for ax, metric in zip(axes, METRICS, strict=True):
        for i, split in enumerate(SPLITS):
            parts = [doc["summary"][m][split] for m in methods]
            values = [p[metric] for p in parts]
            bars = ax.bar(x + (i - 0.5) * width, values, width, label=split, color=colors[split])
            # A ratio with a zero denominator is 1.0 by definition: the n under each value
            # tells such a bar apart from a measured 1.0.
            counts = [_denominator(p, metric) for p in parts]
            labels = [f"{v:.2f}\nn={n}" for v, n in zip(values, counts, strict=True)]
            ax.bar_label(bars, labels=labels, fontsize=6, padding=1)
        ax.set_title(metric)
        ax.set_xticks(x, methods)
        ax.set_ylim(0, 1.2)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("pooled over all scenarios")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"Straight vs rotating (|ω| > 2°/sample), {len(doc['scenarios'])} scenarios")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _denominator(part: Mapping[str, Any], metric: str) -> int:
    if metric == "precision":
        return int(part["tp"] + part["fp"])
    if metric == "recall":
        return int(part["tp"] + part["fn"])
    return int(2 * part["tp"] + part["fp"] + part["fn"])


def plot_time_to_detect(path: Path, methods: Sequence[str], pooled: Mapping[str, Score]) -> Path:
    """Per method, every detected object's delay as a dot over a box; missed in the label."""
    fig, ax = plt.subplots(figsize=(1.6 * max(len(methods), 3) + 1.5, 3.8))
    rng = np.random.default_rng(0)  # fixed jitter: the same run draws the same picture
    for i, m in enumerate(methods):
        overall = pooled[m].overall
        delays = np.asarray(overall.delays_samples, dtype=float)
        if delays.size:
            ax.boxplot(delays, positions=[i], widths=0.5, showfliers=False)
            jitter = rng.uniform(-0.15, 0.15, delays.size)
            ax.scatter(i + jitter, delays, s=10, alpha=0.6, color="#4C72B0", zorder=3)
    labels = [
        f"{m}\n(n={len(pooled[m].overall.delays_samples)}, missed {pooled[m].overall.missed})"
        for m in methods
    ]
    ax.set_xticks(range(len(methods)), labels, fontsize=8)
    ax.set_xlim(-0.6, len(methods) - 0.4)
    ax.set_ylabel("samples, first observation → first TP")
    ax.set_title("Time to detect a dynamic object")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_compute(path: Path, methods: Sequence[str], results: Sequence[RunResult]) -> Path:
    """Per method, the distribution of per-sample compute time (log scale, ms)."""
    fig, ax = plt.subplots(figsize=(1.4 * max(len(methods), 3) + 1.5, 3.8))
    data = [np.asarray([t for r in results for t in r.compute_ms[m]]) for m in methods]
    positive = [d[d > 0] if d.size else np.array([np.nan]) for d in data]
    ax.boxplot(positive, positions=range(len(methods)), widths=0.5, showfliers=True)
    ax.set_xticks(range(len(methods)), methods)
    ax.set_yscale("log")
    ax.set_ylabel("ms per sample (classify / fuse)")
    ax.set_title("Compute time per sample, in-process")
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}"


def markdown(doc: Mapping[str, Any], results: Sequence[RunResult]) -> str:
    """The report text: summary table (same columns as the console table), per-scenario F1."""
    methods = list(doc["methods"])
    references = list(doc.get("references", []))
    lines = [
        "# dynobs evaluation",
        "",
        f"{len(doc['scenarios'])} scenarios, methods: {', '.join(methods)}. "
        "Scoring: design §7 (dynamic reports and dynamic objects assigned one to one within "
        "15 px of the object's boundary, so a second report on one object is a false positive; "
        "rotating = |true ω| > 2°/sample). Reference rows on the same samples: `all-dynamic` "
        "(every segment reported dynamic, the floor) and `oracle` (every segment labelled as "
        "its true object from that object's second observed sample: a per-segment oracle, "
        "not an upper bound, since split segments count as false positives).",
        "",
        "## Summary (pooled)",
        "",
        "| method | TP | FP | FN | TN | precision | recall | F1 | F1 straight | F1 rotating "
        "| time to detect | missed | ms/sample |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in [*methods, *references]:
        s = doc["summary"][m]
        times = [t for r in results for t in r.compute_ms[m]] if m in methods else []
        ms = float(np.mean(times)) if times else None
        lines.append(
            f"| {m} | {s['tp']} | {s['fp']} | {s['fn']} | {s['tn']} | {_fmt(s['precision'])} "
            f"| {_fmt(s['recall'])} | {_fmt(s['f1'])} | {_fmt(s['straight']['f1'])} "
            f"| {_fmt(s['rotating']['f1'])} | {_fmt(s['time_to_detect'], 1)} | {s['missed']} "
            f"| {_fmt(ms, 3)} |"
        )
    lines += tracking_markdown(doc)
    lines += [
        "",
        "![precision, recall, F1 straight vs rotating](scores.png)",
        "",
        "![time to detect](time_to_detect.png)",
        "",
        "![compute time](compute.png)",
        "",
        "## Per scenario (F1; collisions; min clearance px)",
        "",
        "| scenario | " + " | ".join([*methods, *references]) + " | collisions | min clearance |",
        "|---|" + "---:|" * (len(methods) + len(references) + 2),
    ]
    for sc in doc["scenarios"]:
        f1s = " | ".join(_fmt(sc["metrics"][m]["f1"]) for m in [*methods, *references])
        lines.append(
            f"| {sc['name']} | {f1s} | {sc['collisions']} | {_fmt(sc['min_clearance'], 1)} |"
        )
    return "\n".join(lines) + "\n"


def tracking_markdown(doc: Mapping[str, Any]) -> list[str]:
    """The pooled tracking metrics (design §7) as a markdown table; none without trackers."""
    tracking = doc.get("tracking", {})
    if not tracking:
        return []
    lines = [
        "",
        "## Tracking (pooled; dynamic tracks against observed dynamic objects)",
        "",
        "| method | MOTA | MOTP px | ID switches | objects | misses | FP | velocity RMSE "
        "px/sample |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m, t in tracking.items():
        lines.append(
            f"| {m} | {_fmt(t['mota'])} | {_fmt(t['motp_px'])} | {t['id_switches']} "
            f"| {t['objects']} | {t['misses']} | {t['false_positives']} "
            f"| {_fmt(t['velocity_rmse_px_per_sample'])} |"
        )
    return lines
