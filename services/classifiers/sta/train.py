"""``dynobs train sta`` and ``dynobs sta classify`` (paper §2.1, Fig. 6).

The CLI (deploy/cli.py) calls :func:`add_train_parser` under its ``train`` sub-commands and
:func:`add_parser` at top level; both set ``args.func`` to the function that runs them.
``python -m services.classifiers.sta.train train sta [--out FILE] [--seed S]`` and
``... sta classify --velocity V --voc Y1,Y2`` do the same without the CLI.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .classifier import DEFAULT_WEIGHTS
from .dataset import DatasetConfig, Experiences, generate_experiences
from .network import NetworkConfig, NumpyNet, TrainResult, WeightsError

DEFAULT_SEED = 7
"""The seed the shipped weights were trained with."""

GRID_VELOCITIES = (2.0, 2.7, 3.2, 4.0, 5.0)
GRID_COUNTS = tuple(range(0, 13))


def decision_grid() -> tuple[np.ndarray, np.ndarray]:
    """The fixed (v_r, [y1, y2]) grid on which retraining must reproduce the decisions."""
    v, y1, y2 = np.meshgrid(GRID_VELOCITIES, GRID_COUNTS, GRID_COUNTS, indexing="ij")
    return v.reshape(-1), np.column_stack([y1.reshape(-1), y2.reshape(-1)])


def grid_decisions(net: NumpyNet) -> str:
    """The net's decisions on :func:`decision_grid` as a string of 0/1."""
    v, voc = decision_grid()
    return "".join("1" if p >= 0.5 else "0" for p in net.probability(v, voc))


PAPER_EXAMPLES: tuple[tuple[float, int, int, int], ...] = (
    (3.2, 9, 9, 0),  # §2.1, Fig. 3c: static
    (3.2, 4, 3, 1),  # §2.1, Fig. 3b: dynamic
    *((v, 0, 0, 1) for v in (2.0, 2.5, 3.0, 3.2, 3.5, 4.0, 4.5, 5.0)),  # §2.1, Fig. 4
    (3.2, 3, 3, 1),  # Fig. 18, sensor 13
    (3.2, 2, 3, 1),  # Fig. 18, sensor 14
    (2.7, 7, 0, 1),  # Fig. 19b, sensor 10
    (2.7, 8, 0, 1),  # Fig. 19c, sensor 12
)
"""(v_r, y1, y2, tag) the paper states; the shipped weights must reproduce every one."""


@dataclass(frozen=True)
class TrainReport:
    result: TrainResult
    experiences: Experiences
    confusion: dict[str, int]
    """Held-out experiences: tp, fp, fn, tn (dynamic = positive)."""
    accuracy: float
    paper_examples_ok: bool
    seconds: float


def train(seed: int = DEFAULT_SEED, dataset: DatasetConfig | None = None,
          network: NetworkConfig | None = None, progress: bool = False) -> TrainReport:
    """Generate experiences, fit the network on the training episodes, score the held-out."""
    from .fit import train_network  # torch: training only, never at run time

    start = time.perf_counter()
    dataset = dataset or DatasetConfig()
    net_config = network or NetworkConfig(seed=seed)
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=dataset.episodes + net_config.epochs, desc="sta", unit="step",
                   file=sys.stderr)
    tick = (lambda _i: bar.update(1)) if bar is not None else None
    try:
        data = generate_experiences(dataset, seed=seed, progress=tick)
        train_rows = ~data.holdout
        if not train_rows.any() or train_rows.all():
            raise ValueError("need experiences in both the training and the held-out episodes; "
                             "raise DatasetConfig.episodes")
        meta = {
            "seed": seed,
            "dataset": {k: v for k, v in asdict(dataset).items() if k != "sensor"},
            "experiences": int(len(data.tags)),
            "dynamic_share": float(data.tags.mean()),
        }
        result = train_network(data.inputs[train_rows], data.tags[train_rows], net_config,
                               progress=tick, meta=meta)
    finally:
        if bar is not None:
            bar.close()
    held = data.holdout
    pred = result.net.probability(data.inputs[held, 0], data.inputs[held, 1:]) >= 0.5
    truth = data.tags[held] == 1
    confusion = {
        "tp": int(np.sum(pred & truth)), "fp": int(np.sum(pred & ~truth)),
        "fn": int(np.sum(~pred & truth)), "tn": int(np.sum(~pred & ~truth)),
    }
    accuracy = float(np.mean(pred == truth))
    info = json.loads(result.net.meta)
    info["grid_decisions"] = grid_decisions(result.net)
    info["holdout"] = {"confusion": confusion, "accuracy": accuracy}
    net = NumpyNet(**{**asdict(result.net), "meta": json.dumps(info, sort_keys=True)})
    result = TrainResult(net=net, error_curve=result.error_curve)
    return TrainReport(
        result=result,
        experiences=data,
        confusion=confusion,
        accuracy=accuracy,
        paper_examples_ok=not paper_example_failures(net),
        seconds=time.perf_counter() - start,
    )


def paper_example_failures(net: NumpyNet) -> list[str]:
    """The PAPER_EXAMPLES the net gets wrong, as readable lines (empty = all hold)."""
    out = []
    for v, y1, y2, tag in PAPER_EXAMPLES:
        p = float(net.probability(v, np.array([[y1, y2]]))[0])
        if (p >= 0.5) != bool(tag):
            out.append(f"v_r={v} VOC [{y1}, {y2}]: P(dynamic)={p:.3f}, paper says "
                       f"{'dynamic' if tag else 'static'}")
    return out


def write_report(report: TrainReport, out: Path) -> tuple[Path, Path]:
    """The error-decay curve (Fig. 6) as a PNG and a JSON summary, next to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = out.parent
    png = folder / f"{out.stem}_error_curve.png"
    summary = folder / f"{out.stem}_report.json"
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.arange(1, len(report.result.error_curve) + 1), report.result.error_curve)
    ax.set_xlabel("epoch (full-batch RPROP)")
    ax.set_ylabel("training cross-entropy")
    ax.set_yscale("log")
    ax.set_title("STA network error decay (cf. paper Fig. 6)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    data = report.experiences
    summary.write_text(json.dumps({
        "weights": str(out),
        "experiences": int(len(data.tags)),
        "train_experiences": int(np.sum(~data.holdout)),
        "holdout_experiences": int(np.sum(data.holdout)),
        "holdout_confusion": report.confusion,
        "holdout_accuracy": report.accuracy,
        "final_error": float(report.result.error_curve[-1]),
        "paper_examples_failing": paper_example_failures(report.result.net),
        "seconds": report.seconds,
    }, indent=2) + "\n")
    return png, summary


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """``train sta``: register under the CLI's ``train`` sub-commands."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sta", help="regenerate the STA network from simulated experience (paper §2.1)")
    p.add_argument("--out", type=Path, default=DEFAULT_WEIGHTS,
                   help=f"weights file to write (default: the shipped {DEFAULT_WEIGHTS.name})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"seed of the data and the weights (default {DEFAULT_SEED})")
    p.add_argument("--episodes", type=int, default=DatasetConfig().episodes,
                   help="simulated approaches (default %(default)s)")
    p.add_argument("--epochs", type=int, default=NetworkConfig().epochs,
                   help="full-batch RPROP epochs (default %(default)s)")
    p.set_defaults(func=run_train)
    return p


def run_train(args: argparse.Namespace) -> int:
    out = Path(args.out)
    report = train(seed=args.seed, dataset=DatasetConfig(episodes=args.episodes),
                   network=NetworkConfig(seed=args.seed, epochs=args.epochs), progress=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    report.result.net.save(out)
    png, summary = write_report(report, out)
    c = report.confusion
    print(f"wrote {out} ({len(report.experiences.tags)} experiences, {report.seconds:.1f} s)")
    print(f"held-out confusion (dynamic = positive): tp {c['tp']}  fp {c['fp']}  "
          f"fn {c['fn']}  tn {c['tn']}   accuracy {report.accuracy:.3f}")
    print(f"error curve: {png}\nreport: {summary}")
    failures = paper_example_failures(report.result.net)
    for line in failures:
        print(f"paper example not reproduced: {line}", file=sys.stderr)
    return 0 if not failures else 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """``sta classify``: register at the CLI's top level."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sta", help="ask the STA network about one experience")
    sub = p.add_subparsers(dest="sta_command", required=True)
    c = sub.add_parser("classify", help="label and P(dynamic) of one (v_r, VOC) experience")
    c.add_argument("--velocity", type=float, required=True,
                   help="robot's average velocity v_r, px/sample")
    c.add_argument("--voc", type=_voc, required=True,
                   help="the VOC as Y1,Y2: far count, medium count")
    c.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS,
                   help="weights file (default: the shipped one)")
    c.set_defaults(func=run)
    return p


def _voc(text: str) -> tuple[int, int]:
    parts = text.split(",")
    try:
        y1, y2 = (int(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--voc must be two non-negative integers Y1,Y2, got {text!r}") from None
    if y1 < 0 or y2 < 0:
        raise argparse.ArgumentTypeError(f"--voc counts must be >= 0, got {text!r}")
    return y1, y2


def run(args: argparse.Namespace) -> int:
    """``sta classify``: print the label and probability."""
    try:
        net = NumpyNet.load(Path(args.weights))
    except WeightsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    p = float(net.probability(args.velocity, np.array([args.voc]))[0])
    label = "dynamic" if p >= 0.5 else "static"
    y1, y2 = args.voc
    print(f"v_r={args.velocity:g} VOC [{y1}, {y2}]: {label} (P(dynamic) = {p:.3f})")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.classifiers.sta.train")
    sub = parser.add_subparsers(dest="command", required=True)
    train_sub = sub.add_parser("train").add_subparsers(dest="what", required=True)
    add_train_parser(train_sub)
    add_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
