"""deploy.render: ``dynobs render`` on a real recorded run, the drawing functions, bad input.

The recording is made once per session (tests/deploy/conftest.py, shared with test_record)
by a real ``dynobs run --record`` of paper Fig. 3(b) (17 samples, one walker coming head-on:
the shortest paper scenario with a moving object, so the pictures have dynamic detections
and a dynamic track to draw).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import msgpack  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from deploy import cli  # noqa: E402
from deploy.drawing import DYNAMIC_COLOR, SampleFrame, draw_sample, draw_summary  # noqa: E402
from deploy.record import read_recording  # noqa: E402
from deploy.render import Collected, choose_seqs, collect  # noqa: E402
from protocol import Pose, encode, keys, unpack  # noqa: E402
from tests.deploy.conftest import (  # noqa: E402
    FIG3B,
    FIG3B_SAMPLES,
    RECORDED_RUN_PORT,
    RecordedRun,
)

PORT = 27530
SCENARIO = "sim/scenarios/paper/fig3b.toml"
SAMPLES = 17


def write_mcap(path: Path, messages: Sequence[tuple[str, bytes]], robot: str = "r1") -> Path:
    """An MCAP file in the dynobs recording format (deploy/record.py's docstring)."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile="", library="dynobs test")
        writer.add_metadata("dynobs", {"robot": robot, "keyexpr": f"dynobs/{robot}/**",
                                       "started_utc": "2024-01-01T00:00:00+00:00"})
        channels: dict[str, int] = {}
        counts: dict[str, int] = {}
        now = time.time_ns()
        for i, (key, payload) in enumerate(messages):
            if key not in channels:
                channels[key] = writer.register_channel(
                    topic=key, message_encoding="msgpack", schema_id=0,
                    metadata={"robot": robot})
                counts[key] = 0
            writer.add_message(channel_id=channels[key], log_time=now + i, publish_time=now + i,
                               data=payload, sequence=counts[key])
            counts[key] += 1
        writer.finish()
    return path


@pytest.fixture(scope="module")
def recording(fig3b_recording: RecordedRun) -> Path:
    """``dynobs run SCENARIO --record`` on PORT: tests/deploy/conftest.py's, once per session
    (test_record checks the same recording)."""
    assert (fig3b_recording.path.name, FIG3B, FIG3B_SAMPLES, RECORDED_RUN_PORT) == (
        "fig3b.mcap", SCENARIO, SAMPLES, PORT)
    return fig3b_recording.path


@pytest.fixture(scope="module")
def messages(recording: Path) -> list[tuple[str, bytes]]:
    return [(m.key, m.payload) for m in read_recording(recording)]


def _render(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(["render", *argv])
    got = capsys.readouterr()
    return code, got.out, got.err


def _png_ok(path: Path) -> np.ndarray:
    """The image, after checking it is a real picture: big, many colours, mostly not blank."""
    assert path.stat().st_size > 20_000, path
    img = mpimg.imread(path)[:, :, :3]
    assert img.shape[0] > 400 and img.shape[1] > 600
    colours = np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 100, f"{path}: only {len(colours)} colours"
    return img


def _reddish(img: np.ndarray) -> int:
    """Pixels near DYNAMIC_COLOR (#d62728): the picture shows something dynamic."""
    target = np.array([0xD6, 0x27, 0x28]) / 255.0
    return int((np.abs(img - target).max(axis=2) < 0.08).sum())


# ---------------------------------------------------------------------------- the command


def test_default_draws_the_last_sample_and_the_summary(recording: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _render(capsys, str(recording), "--out", str(tmp_path))
    assert code == 0, err
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [f"fig3b-seq{SAMPLES - 1:05d}.png", "fig3b-summary.png"]
    assert out.split() == [str(tmp_path / n) for n in (f"fig3b-seq{SAMPLES - 1:05d}.png",
                                                        "fig3b-summary.png")]
    last = _png_ok(tmp_path / names[0])
    summary = _png_ok(tmp_path / names[1])
    # The walker is dynamic in the truth (filled pale red) and fusion tracks it (red ring and
    # arrow); the summary draws its path and the fused dynamic track positions in red.
    assert _reddish(last) > 50 and _reddish(summary) > 50
    assert "2 PNGs" in err and "bad messages" not in err


def test_seq_and_every_choose_the_samples(recording: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _render(capsys, str(recording), "--out", str(tmp_path), "--seq", "3", "8",
                           "--every", "5")
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"fig3b-seq{s:05d}.png" for s in (0, 3, 5, 8, 10, 15)] + ["fig3b-summary.png"])


def test_default_out_dir_is_beside_the_file(recording: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "run.mcap"
    copy.write_bytes(recording.read_bytes())
    code, _, err = _render(capsys, str(copy), "--scenario", "walker test")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "run-render").iterdir()) == [
        f"walker_test-seq{SAMPLES - 1:05d}.png", "walker_test-summary.png"]


# ---------------------------------------------------------------------------- pure parts


def test_collect_gathers_every_drawable_stream_per_seq(messages: list[tuple[str, bytes]]
                                                       ) -> None:
    got = collect(messages, "r1")
    assert sorted(got.frames) == list(range(SAMPLES))
    assert not got.bad and got.duplicates == 0
    assert got.robot_radius_px == 5.0  # from sim/scan's sensor_radius
    for f in got.frames.values():
        assert f.truth is not None and f.pose is not None and f.points is not None
        assert f.tracks is not None
        assert {"sta", "mba", "cba1", "cba2"} <= set(f.reports)
    assert any(o.dynamic for o in got.frames[0].truth.objects)  # type: ignore[union-attr]


def test_draw_sample_draws_each_stream_with_title_and_px_axes(
        messages: list[tuple[str, bytes]]) -> None:
    got = collect(messages, "r1")
    frame = got.frames[SAMPLES - 1]
    fig, ax = plt.subplots()
    try:
        labels = draw_sample(ax, frame, f"fig3b/{frame.seq}")
        assert ax.get_title() == f"fig3b/{SAMPLES - 1}"
        assert ax.get_xlabel() == "x (px)" and ax.get_ylabel() == "y (px)"
        assert ax.get_aspect() == 1.0
        box = ax.get_legend()
        assert box is not None
        legend = [t.get_text() for t in box.get_texts()]
        assert legend == labels
        for method in frame.reports:
            assert any(t.startswith(f"{method} (") for t in legend), legend
        # Paper order first, then the plugins.
        methods = [t.split(" ")[0] for t in legend if t.split(" ")[0] in frame.reports]
        assert methods[:4] == ["sta", "mba", "cba1", "cba2"]
        assert frame.tracks is not None
        assert f"fused track ({len(frame.tracks.tracks)}; arrow = 5 samples)" in legend
        assert {"robot (estimate)", "robot (truth)", "map points (last 5 samples)",
                "obstacle, moving (truth)", "dynamic", "static"} <= set(legend)
        # One marker per detection of every method, each in its label's colour.
        n_detections = sum(len(r.objects) for r in frame.reports.values())
        markers = [ln for ln in ax.get_lines() if ln.get_marker() not in ("None", "", None)
                   and np.size(ln.get_xdata()) == 1 and ln.get_markersize() == 6]
        assert len(markers) == n_detections
        dynamic = sum(o.label == "dynamic" for r in frame.reports.values() for o in r.objects)
        assert sum(ln.get_markerfacecolor() == DYNAMIC_COLOR for ln in markers) == dynamic
    finally:
        plt.close(fig)


def test_draw_sample_of_an_empty_frame_draws_nothing_but_the_axes() -> None:

    fig, ax = plt.subplots()
    try:
        assert draw_sample(ax, SampleFrame(seq=4), "x/4") == []
        assert ax.get_legend() is None and ax.get_title() == "x/4"
    finally:
        plt.close(fig)


def test_draw_summary_has_both_paths_and_the_dynamic_tracks(
        messages: list[tuple[str, bytes]]) -> None:
    got: Collected = collect(messages, "r1")
    fig, ax = plt.subplots()
    try:
        labels = draw_summary(ax, list(got.frames.values()), "fig3b/summary")
        assert "robot path (truth, from o)" in labels and "robot path (estimate)" in labels
        assert "obstacle path (truth, from o)" in labels
        dyn = sum(t.label == "dynamic" for f in got.frames.values() if f.tracks
                  for t in f.tracks.tracks)
        assert dyn > 0
        assert f"fused dynamic track ({dyn} track-samples)" in labels
    finally:
        plt.close(fig)


def test_choose_seqs() -> None:
    assert choose_seqs([2, 3, 4, 5], None, None) == ([5], [])
    assert choose_seqs([2, 3, 4, 5], [3, 9], None) == ([3], [9])
    assert choose_seqs([2, 3, 4, 5, 6], None, 2) == ([2, 4, 6], [])
    assert choose_seqs([], [1], None) == ([], [1])


# ---------------------------------------------------------------------------- bad input


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "nope.mcap"
    code, _, err = _render(capsys, str(path))
    assert code == 2 and f"{path}: no such file" in err


def test_not_an_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("hello, I am text\n" * 10)
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"))
    assert code == 2 and f"{path}: not an MCAP file" in err
    assert not (tmp_path / "out").exists()


def test_recording_without_drawable_channels(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str],
                                             messages: list[tuple[str, bytes]]) -> None:
    odom = [(k, p) for k, p in messages if k == keys.odom("r1")]
    path = write_mcap(tmp_path / "odom.mcap", odom)
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"))
    assert code == 2
    assert f"{path}: no channel to draw for robot 'r1'" in err
    assert "channels in the file: ['dynobs/r1/sim/odom']" in err


def test_a_bad_message_is_named_counted_and_skipped(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    messages: list[tuple[str, bytes]]) -> None:
    bad_pose = unpack(encode(Pose(robot="r1", seq=5, stamp=0.5)))
    bad_pose["x"] = "left"
    broken = [(k, msgpack.packb(bad_pose) if k == keys.pose("r1") and unpack(p)["seq"] == 5
               else p) for k, p in messages]
    broken.append((keys.tracks("r1"), b"\xc1 garbage"))
    path = write_mcap(tmp_path / "bad.mcap", broken)
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"), "--seq", "5")
    assert code == 0, err
    assert "skipped dynobs/r1/map/pose seq 5: field 'Pose.x': expected a number" in err
    assert "skipped dynobs/r1/perception/fused/tracks seq ?: payload: not valid msgpack" in err
    assert "2 bad messages skipped" in err
    _png_ok(tmp_path / "out" / "bad-seq00005.png")


def test_only_bad_messages_draw_nothing_and_exit_2(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = write_mcap(tmp_path / "junk.mcap", [(keys.pose("r1"), b"\x93\x01\x02\x03")] * 3)
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"))
    assert code == 2
    assert err.count("skipped dynobs/r1/map/pose seq ?: payload: expected a msgpack map") == 3
    assert not list((tmp_path / "out").iterdir())


def test_a_seq_not_recorded_is_reported(recording: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _render(capsys, str(recording), "--out", str(tmp_path), "--seq", "99")
    assert code == 0  # the summary is still drawn
    assert f"seq 99 not in the recording (seqs 0..{SAMPLES - 1}), skipped" in err
    assert [p.name for p in tmp_path.iterdir()] == ["fig3b-summary.png"]


def test_two_robots_need_a_choice(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                  messages: list[tuple[str, bytes]]) -> None:
    pose = [(k, p) for k, p in messages if k == keys.pose("r1")]
    both = pose + [(keys.pose("r2"), p) for _, p in pose]
    path = write_mcap(tmp_path / "two.mcap", both)
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"))
    assert code == 2 and "robots ['r1', 'r2'] recorded; choose one with --robot" in err
    code, _, err = _render(capsys, str(path), "--out", str(tmp_path / "out"), "--robot", "r2")
    assert code == 0, err
    assert (tmp_path / "out" / "two-summary.png").is_file()


def test_bad_every(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _render(capsys, str(recording), "--every", "0")
    assert code == 2 and "--every must be >= 1, got 0" in err


# ---------------------------------------------------------------------------- pictures (issue #15)


def test_a_sample_picture_has_time_cones_method_legend_and_follows_the_robot(
        messages: list[tuple[str, bytes]]) -> None:
    from matplotlib.collections import PatchCollection
    from matplotlib.quiver import Quiver

    from deploy.drawing import sample_title
    from deploy.drawing_parts import METHOD_NAMES, reach_px

    assert sample_title("fig3b", 16, 0.1) == "fig3b - sample 16, t = 1.6 s"
    got = collect(messages, "r1")
    frame = got.frames[SAMPLES - 1]
    assert frame.scan is not None and frame.pose is not None and frame.tracks is not None
    fig, ax = plt.subplots()
    try:
        legend = draw_sample(ax, frame, sample_title("fig3b", frame.seq, 0.1))
        assert ax.get_title() == "fig3b - sample 16, t = 1.6 s"
        for method in ("sta", "mba", "cba1", "cba2"):
            n = len(frame.reports[method].objects)
            assert f"{method} ({n}): {METHOD_NAMES[method]}" in legend
        # The sonar ring: one cone per beam with an echo, from the rim to the echo.
        echoes = int(np.isfinite(frame.scan.ranges).sum())
        cones = [c for c in ax.collections if isinstance(c, PatchCollection)]
        assert len(cones) == 1 and len(cones[0].get_paths()) == echoes > 0
        assert f"sonar cone to its echo ({echoes} of 24 beams)" in legend
        # Centred on the estimated robot, its sonar's reach to every side.
        half = reach_px(frame.scan)
        assert np.mean(ax.get_xlim()) == pytest.approx(frame.pose.x)
        assert np.mean(ax.get_ylim()) == pytest.approx(frame.pose.y)
        assert np.diff(ax.get_xlim())[0] == pytest.approx(2 * half)
        # Arrows only for the dynamic tracks.
        arrows = [c for c in ax.collections if isinstance(c, Quiver)]
        dynamic = sum(t.label == "dynamic" for t in frame.tracks.tracks)
        assert sum(q.N for q in arrows) == dynamic
    finally:
        plt.close(fig)


def test_static_tracks_get_no_velocity_arrow() -> None:
    from matplotlib.quiver import Quiver

    from protocol import Track, Tracks

    cov = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))

    def track(i: int, label: str) -> Track:
        return Track(id=i, label=label, confidence=0.9, votes={}, position=(10.0 * i, 0.0),
                     velocity=(2.0, 1.0), covariance=cov, state="confirmed")

    frame = SampleFrame(seq=3, tracks=Tracks(robot="r1", seq=3, stamp=0.3, tracks=(
        track(1, "static"), track(2, "dynamic"), track(3, "static"))))
    fig, ax = plt.subplots()
    try:
        draw_sample(ax, frame, "x")
        arrows = [c for c in ax.collections if isinstance(c, Quiver)]
        assert [q.N for q in arrows] == [1]
        assert arrows[0].X[0] == pytest.approx(20.0)  # the dynamic track's
    finally:
        plt.close(fig)
    only_static = SampleFrame(seq=3, tracks=Tracks(robot="r1", seq=3, stamp=0.3, tracks=(
        track(1, "static"),)))
    fig, ax = plt.subplots()
    try:
        draw_sample(ax, only_static, "x")
        assert not [c for c in ax.collections if isinstance(c, Quiver)]
    finally:
        plt.close(fig)


def test_the_summary_carries_the_score(messages: list[tuple[str, bytes]], tmp_path: Path
                                       ) -> None:
    from deploy.drawing import plot_summary
    from deploy.drawing_parts import draw_score
    from deploy.render import score_of
    from deploy.results import eval_json

    got = collect(messages, "r1")
    lines = score_of(got, "fig3b")
    assert lines[0].split() == ["method", "tp", "fp", "fn", "prec", "rec", "f1", "ttd"]
    rows = {ln.split()[0]: ln.split() for ln in lines[1:-1]}
    assert list(rows) == ["sta", "mba", "cba1", "cba2", *sorted(set(rows) - {
        "sta", "mba", "cba1", "cba2", "fused"}), "fused"]
    assert lines[-1].endswith("px") and "collisions" in lines[-1]
    # The same numbers as the run's own scoring (deploy.results, design §7).
    from deploy.recorder import RunAccumulator
    from deploy.results import FUSED

    acc = RunAccumulator("fig3b", SAMPLES, tuple(rows), got.robot_radius_px)
    for f in got.frames.values():
        acc.add_truth(f.truth)  # type: ignore[arg-type]
        for m, r in f.reports.items():
            acc.add_report(m, r)
        acc.add_tracks(f.tracks)  # type: ignore[arg-type]
    doc = eval_json([acc.result()], list(rows))
    for method in rows:
        assert float(rows[method][6]) == pytest.approx(doc["summary"][method]["f1"], abs=0.0051)
    assert FUSED in rows
    fig, ax = plt.subplots()
    try:
        draw_score(ax, lines)
        assert any(t.get_text().startswith("score (design §7)\nmethod") for t in ax.texts)
    finally:
        plt.close(fig)
    _png_ok(plot_summary(tmp_path / "s.png", list(got.frames.values()), "fig3b", lines))
