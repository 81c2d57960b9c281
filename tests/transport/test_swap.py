"""Runtime swap of classifiers (issue #6 item 3): real node processes over loopback.

A router session in the test feeds real spine messages (simulated fig18: Pose, PointWindow,
Features, Scan per seq) to a ``services.classifiers.node`` process and watches
``perception/*/objects`` and the liveliness tokens while ``dynobs swap``/``dynobs stop`` drive
it. Ports 7800-7809 are this file's.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from deploy import cli
from protocol import Message, decode, encode, keys
from services.classifiers import registry
from services.classifiers.node import SwapRequest, build_classifier, parse_swap_request
from services.convert import data_to_scan, estimate_to_pose, segments_to_features
from tests.transport.helpers import REPO, endpoint, output, process, router, wait_until
from transport.session import alive_services

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
PLUGIN_SRC = REPO / "tests/plugin_pkg/src"
SAMPLE_PERIOD_S = 0.04
"""Feed rate of the test: fast enough for short tests, slow enough for a busy 2-core host."""


# ---------------------------------------------------------------------------- spine data


def spine_messages(samples: int, robot: str = "r1") -> list[list[Message]]:
    """Per seq, the spine's messages of a simulated fig18 run (cores, no transport)."""
    from services.convert import sample_to_scan_data, scenario_start_pose, window_points_xy
    from services.features.core import extract_features
    from services.odometry.core import MapBuilder, MapBuilderConfig
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    scenario = dataclasses.replace(load_scenario(FIG18), samples=samples)
    sim = Simulation(scenario)
    mapper = MapBuilder(MapBuilderConfig(start_pose=scenario_start_pose(scenario)))
    out: list[list[Message]] = []
    from protocol import PointWindow

    while not sim.done:
        s = sim.step()
        scan = sample_to_scan_data(s)
        pose, window = mapper.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        segments = extract_features(scan, window_points_xy(window, s.seq, len(scan.ranges_px)))
        stamp = float(s.seq)
        out.append([
            data_to_scan(scan, robot, s.seq, stamp),
            estimate_to_pose(pose, robot, s.seq, stamp),
            PointWindow(robot=robot, seq=s.seq, stamp=stamp, points=window),
            segments_to_features(segments, robot, s.seq, stamp),
        ])
    return out


class Feed:
    """Publishes the spine per seq on a thread and records every report it hears."""

    def __init__(self, session: Any, samples: int) -> None:
        self.session = session
        self.payloads = [[(self._key(m), encode(m)) for m in msgs]
                         for msgs in spine_messages(samples)]
        self.reports: list[tuple[str, int, float]] = []
        """(method, seq, monotonic time heard)"""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        session.declare_subscriber(keys.perception("*"), self._on_report)

    @staticmethod
    def _key(msg: Message) -> str:
        by_type = {"Scan": keys.scan, "Pose": keys.pose, "PointWindow": keys.points,
                   "Features": keys.features}
        return by_type[msg.TYPE]()

    def _on_report(self, sample: Any) -> None:
        msg = decode(sample.payload.to_bytes())
        with self._lock:
            self.reports.append((keys.method_from_perception_key(str(sample.key_expr)) or "",
                                 msg.seq, time.monotonic()))

    def _run(self) -> None:
        for per_seq in self.payloads:
            if self._stop.is_set():
                return
            for key, payload in per_seq:
                self.session.put(key, payload)
            time.sleep(SAMPLE_PERIOD_S)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def seqs(self, method: str, after: float = 0.0) -> list[int]:
        with self._lock:
            return [seq for m, seq, t in self.reports if m == method and t >= after]


@contextmanager
def classifier_node(port: int, method: str) -> Iterator[Any]:
    with process(["-m", "services.classifiers.node", "--method", method,
                  "--connect", endpoint(port), "--log-level", "WARNING"]) as proc:
        yield proc


def dynobs(port: int, *argv: str) -> int:
    return cli.main([*argv, "--connect", endpoint(port)])


def alive(session: Any) -> set[str]:
    return alive_services(session, "r1", timeout_s=1.0)


def wait_alive(session: Any, expected: set[str], proc: Any, timeout_s: float = 30.0) -> None:
    if wait_until(lambda: alive(session) == expected, timeout_s, step_s=0.2) is None:
        if proc.poll() is not None:
            raise AssertionError(output(proc, 1.0))
        raise AssertionError(f"alive {alive(session)}, expected {expected}")


# ---------------------------------------------------------------------------- pure parts


def test_swap_request_parsing_names_the_bad_field() -> None:
    req = parse_swap_request(json.dumps({"to": "cba1", "weights": "w.npz"}).encode(), {})
    assert req == SwapRequest("cba1", Path("w.npz"))
    assert parse_swap_request(None, {"to": "kf"}) == SwapRequest("kf", None)
    with pytest.raises(ValueError, match="'to' .* and/or 'weights'"):
        parse_swap_request(b"{}", {})
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['too'\]"):
        parse_swap_request(b'{"too": "kf"}', {})
    with pytest.raises(ValueError, match="to must be a non-empty string"):
        parse_swap_request(b'{"to": 3}', {})
    with pytest.raises(ValueError, match="not JSON"):
        parse_swap_request(b"{", {})
    with pytest.raises(ValueError, match="method 'a/b'"):
        parse_swap_request(b'{"to": "a/b"}', {})


def test_build_classifier_refuses_unknown_methods_and_missing_weights(tmp_path: Path) -> None:
    assert build_classifier(SwapRequest("kf"), "mba").name == "kf"
    assert build_classifier(SwapRequest(weights=None, to="mba"), "mba").name == "mba"
    with pytest.raises(ValueError, match="unknown classifier 'nope'"):
        build_classifier(SwapRequest("nope"), "mba")
    with pytest.raises(ValueError, match="has no weights"):
        build_classifier(SwapRequest(weights=tmp_path / "w.npz"), "mba")


def test_build_classifier_loads_sta_weights_and_names_a_bad_file(tmp_path: Path) -> None:
    from services.classifiers.sta.classifier import DEFAULT_WEIGHTS

    assert build_classifier(SwapRequest("sta", DEFAULT_WEIGHTS), "mba").name == "sta"
    bad = tmp_path / "bad.npz"
    bad.write_text("not weights")
    with pytest.raises(ValueError, match="bad.npz"):
        build_classifier(SwapRequest(weights=bad), "sta")


# ---------------------------------------------------------------------------- processes


def test_swap_in_place_follows_the_method_refuses_bad_requests_and_stops(
    capsys: pytest.CaptureFixture[str],
) -> None:
    port = 7801
    with router(port) as session, classifier_node(port, "mba") as proc:
        feed = Feed(session, samples=400)
        wait_alive(session, {"mba"}, proc)
        feed.start()
        try:
            assert wait_until(lambda: len(feed.seqs("mba")) >= 3, 20.0), output(proc, 1.0)

            # mba -> cba1: cba1 needs points + pose, which mba never subscribed to.
            capsys.readouterr()
            assert dynobs(port, "swap", "r1", "mba", "--to", "cba1") == 0
            swapped_at = time.monotonic()
            said = capsys.readouterr().out
            assert "r1: mba -> cba1" in said, said
            next_seq = int(said.split("from seq ")[1].split(")")[0])
            assert wait_until(lambda: feed.seqs("cba1"), 2.0), output(proc, 1.0)
            time.sleep(0.5)
            mba, cba1 = feed.seqs("mba"), feed.seqs("cba1")
            # Between samples: mba up to next_seq - 1, cba1 after it; cba1 may skip the
            # samples in flight whose points were published before it subscribed to them
            # (its compiled scipy parts are loaded before it announces, Classifier.warm_up).
            assert max(mba) == next_seq - 1, (mba[-3:], next_seq)
            assert next_seq <= min(cba1) <= next_seq + 5, (cba1[:3], next_seq)
            assert not feed.seqs("mba", after=swapped_at + 0.2)
            assert alive(session) == {"cba1"}

            # Refused swaps: the error is printed, exit 1, cba1 keeps publishing.
            assert dynobs(port, "swap", "r1", "cba1", "--to", "nope") == 1
            assert "unknown classifier 'nope'" in capsys.readouterr().err
            assert dynobs(port, "swap", "r1", "cba1", "--weights", "w.npz") == 1
            assert "has no weights to load" in capsys.readouterr().err
            assert dynobs(port, "swap", "r1", "mba", "--to", "kf") == 1  # nobody runs mba now
            assert "no service 'mba'" in capsys.readouterr().err
            refused_at = time.monotonic()
            assert wait_until(lambda: feed.seqs("cba1", after=refused_at), 2.0)
            assert alive(session) == {"cba1"}

            # ... and back, addressed by what the process runs now.
            assert dynobs(port, "swap", "r1", "cba1", "--to", "cba2") == 0
            assert dynobs(port, "swap", "r1", "cba2", "--to", "mba") == 0
            back_at = time.monotonic()
            capsys.readouterr()
            assert wait_until(lambda: feed.seqs("mba", after=back_at), 2.0)
            assert alive(session) == {"mba"}
            status = dynobs(port, "status", "r1", "--json")
            assert status == 0
            st = json.loads(capsys.readouterr().out)["status"]["mba"]
            assert st["process"] == "mba" and st["swaps"] == 3

            assert dynobs(port, "stop", "r1", "mba") == 0
            assert "stopped mba" in capsys.readouterr().out
            log = output(proc, 10.0)
        finally:
            feed.stop()
        assert proc.returncode == 0, log
        assert alive(session) == set()


def test_example_plugin_rule_dynamic_when_a_centre_moved_more_than_2_px(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.syspath_prepend(str(PLUGIN_SRC))
    from dynobs_example_plugin import ExampleClassifier, ExampleConfig

    from services.convert import EMPTY_SCAN
    from services.types import Observation, PoseEstimate, Segment

    def obs(seq: int, *centres: tuple[float, float]) -> Observation:
        segs = tuple(Segment(center=c, endpoints=(c, c), slope=0.0, intercept=c[1], beams=(k,))
                     for k, c in enumerate(centres))
        return Observation(seq=seq, scan=EMPTY_SCAN, pose=PoseEstimate(0, 0, 0), segments=segs)

    clf = ExampleClassifier()
    first = clf.classify(obs(0, (0.0, 0.0), (50.0, 0.0)))
    assert [(d.label, d.confidence) for d in first] == [("static", 0.5)] * 2  # nothing known
    moved = clf.classify(obs(1, (0.5, 0.0), (53.0, 0.0)))
    assert [d.label for d in moved] == ["static", "dynamic"]
    assert moved[0].confidence == pytest.approx(0.5 + 0.5 * 0.75)
    assert moved[1].confidence == pytest.approx(0.75)
    # Farther than match_radius_px: a different object, not a fast one.
    assert clf.classify(obs(2, (0.5, 0.0), (80.0, 0.0)))[1].label == "static"
    clf.reset()
    assert clf.classify(obs(3, (0.5, 0.0)))[0].confidence == 0.5
    with pytest.raises(ValueError, match="match_radius_px"):
        ExampleConfig(moved_threshold_px=3.0, match_radius_px=2.0)


def write_plugin_dist_info(root: Path) -> Path:
    """What ``pip install tests/plugin_pkg`` would leave on sys.path for the entry point."""
    info = root / "dynobs_example_plugin-0.1.0.dist-info"
    info.mkdir()
    info.joinpath("METADATA").write_text(
        "Metadata-Version: 2.1\nName: dynobs-example-plugin\nVersion: 0.1.0\n")
    info.joinpath("entry_points.txt").write_text(
        "[dynobs.classifiers]\nexample = dynobs_example_plugin:ExampleClassifier\n")
    return root


def test_a_third_party_plugin_is_registered_and_swapped_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    site = write_plugin_dist_info(tmp_path)
    assert "example" not in registry.available()
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.syspath_prepend(str(PLUGIN_SRC))
    assert "example" in registry.available()
    assert registry.create("example").name == "example"
    monkeypatch.setenv("PYTHONPATH", f"{site}:{PLUGIN_SRC}")

    port = 7802
    with router(port) as session, classifier_node(port, "kf") as proc:
        feed = Feed(session, samples=300)
        wait_alive(session, {"kf"}, proc)
        feed.start()
        try:
            assert wait_until(lambda: feed.seqs("kf"), 20.0), output(proc, 1.0)
            assert dynobs(port, "swap", "r1", "kf", "--to", "example") == 0
            assert wait_until(lambda: feed.seqs("example"), 2.0), output(proc, 1.0)
            # kf's token goes when its process has ended, a moment after example answered.
            assert wait_until(lambda: alive(session) == {"example"}, 10.0), alive(session)
            assert dynobs(port, "stop", "r1", "example") == 0
            log = output(proc, 10.0)
        finally:
            feed.stop()
        assert proc.returncode == 0, log
