"""deploy.viz: decoded messages -> Foxglove scene entities, and the live viewer process.

The process test speaks the Foxglove WebSocket protocol with a few lines of raw sockets
(no websocket client library is installed): the server's ``advertise`` must list the scene
topics, and a message published on Zenoh must arrive as a ``SceneUpdate`` for a subscriber.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import socket
import time
from typing import Any

import numpy as np
import pytest

from deploy import viz
from deploy.viz import DYNAMIC, STATIC, Entity, entities_for, to_scene_update, topic_for
from protocol import (
    Feature,
    Features,
    GroundTruth,
    ObjectReport,
    PointWindow,
    Pose,
    ReportedObject,
    Scan,
    Track,
    Tracks,
    TruthObject,
    encode,
    keys,
)
from tests.deploy.viewer_client import WebSocket, next_data, next_json, output_lines, wait_line
from tests.transport.helpers import endpoint, output, process, router, wait_until
from transport.session import alive_services, query_json

PORT = 27531
"""Zenoh router of the process test (27530 is test_render's recorded run)."""
COV = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _kinds(entity: Entity) -> dict[str, int]:
    out: dict[str, int] = {}
    for s in entity.shapes:
        out[s.kind] = out.get(s.kind, 0) + 1
    return out


# ---------------------------------------------------------------------------- pure conversion


def test_report_becomes_one_entity_coloured_by_label_with_the_methods_shape() -> None:
    msg = ObjectReport(robot="r1", seq=4, stamp=0.4, method="mba", objects=(
        ReportedObject(center=(10.0, 20.0), label="dynamic", confidence=0.9,
                       endpoints=((8.0, 20.0), (12.0, 20.0))),
        ReportedObject(center=(30.0, 5.0), label="dynamic", confidence=0.6),
        ReportedObject(center=(50.0, 5.0), label="static", confidence=0.8),
    ))
    (e,) = entities_for(msg)
    assert e.id == "perception/mba" and e.stamp_s == 0.4
    kind, z = viz.METHOD_SHAPES["mba"]
    solids = [s for s in e.shapes if s.kind == kind]
    assert [(s.x, s.y, s.color) for s in solids] == [
        (10.0, 20.0, DYNAMIC), (30.0, 5.0, DYNAMIC), (50.0, 5.0, STATIC)
    ]
    assert all(s.z == z for s in solids)
    (line,) = [s for s in e.shapes if s.kind == "line"]
    assert line.points == ((8.0, 20.0), (12.0, 20.0)) and line.color == DYNAMIC


def test_each_paper_method_has_its_own_shape_or_height_and_plugins_share_one() -> None:
    looks = set(viz.METHOD_SHAPES.values())
    assert len(looks) == len(viz.METHOD_SHAPES) == 4
    msg = ObjectReport(robot="r1", seq=0, stamp=0.0, method="kf", objects=(
        ReportedObject(center=(1.0, 2.0), label="static", confidence=1.0),))
    (e,) = entities_for(msg)
    assert e.id == "perception/kf"
    assert (e.shapes[0].kind, e.shapes[0].z) == viz.OTHER_METHOD_SHAPE
    assert viz.OTHER_METHOD_SHAPE not in looks


def test_tracks_get_a_velocity_arrow_only_when_moving() -> None:
    msg = Tracks(robot="r1", seq=9, stamp=0.9, methods=("mba",), tracks=(
        Track(id=3, label="dynamic", confidence=0.8, votes={"mba": "dynamic"},
              position=(100.0, 50.0), velocity=(0.0, -4.0), covariance=COV, state="confirmed"),
        Track(id=4, label="static", confidence=0.7, votes={"mba": "static"},
              position=(10.0, 10.0), velocity=(0.0, 0.0), covariance=COV, state="tentative"),
    ))
    (e,) = entities_for(msg)
    assert e.id == "tracks"
    assert _kinds(e) == {"sphere": 2, "arrow": 1, "text": 2}
    (arrow,) = [s for s in e.shapes if s.kind == "arrow"]
    assert (arrow.x, arrow.y) == (100.0, 50.0)
    assert arrow.heading_rad == pytest.approx(-math.pi / 2)
    assert arrow.size_px == pytest.approx(viz.ARROW_SAMPLES * 4.0)
    assert arrow.color == DYNAMIC
    spheres = [s for s in e.shapes if s.kind == "sphere"]
    assert [(s.color.r, s.color.b) for s in spheres] == [(DYNAMIC.r, DYNAMIC.b),
                                                         (STATIC.r, STATIC.b)]
    assert {s.text for s in e.shapes if s.kind == "text"} == {"3 confirmed", "4 tentative"}


def test_truth_draws_obstacles_by_kind_and_the_true_robot() -> None:
    msg = GroundTruth(robot="r1", seq=2, stamp=0.2, objects=(
        TruthObject(id="box", dynamic=False, velocity=(0.0, 0.0),
                    polygon=((0.0, 0.0), (4.0, 0.0), (4.0, 2.0), (0.0, 2.0))),
        TruthObject(id="walker", dynamic=True, velocity=(1.0, 0.0), circle=(50.0, 60.0, 6.0)),
    ), beam_owner=(), robot_pose=(200.0, 40.0, math.pi / 2))
    truth, robot = entities_for(msg, robot_radius_px=7.0)
    assert truth.id == "truth" and robot.id == "robot/truth"
    (outline,) = [s for s in truth.shapes if s.kind == "line"]
    assert outline.loop and len(outline.points) == 4 and outline.color == viz.TRUTH_STATIC
    assert (outline.x, outline.y) == (2.0, 1.0)
    (disc,) = [s for s in truth.shapes if s.kind == "cylinder"]
    assert (disc.x, disc.y, disc.size_px, disc.color) == (50.0, 60.0, 12.0, viz.TRUTH_DYNAMIC)
    assert {s.text for s in truth.shapes if s.kind == "text"} == {"box", "walker"}
    body = next(s for s in robot.shapes if s.kind == "cylinder")
    heading = next(s for s in robot.shapes if s.kind == "arrow")
    assert (body.x, body.y, body.size_px) == (200.0, 40.0, 14.0)
    assert heading.heading_rad == pytest.approx(math.pi / 2)


def test_points_fade_with_age_and_pose_and_features_are_drawn() -> None:
    pts = np.array([[1.0, 2.0, 10.0, 0.0], [3.0, 4.0, 8.0, 1.0], [5.0, 6.0, 6.0, 2.0]])
    (e,) = entities_for(PointWindow(robot="r1", seq=10, stamp=1.0, points=pts, window=5))
    assert e.id == "points" and _kinds(e) == {"sphere": 3}
    alphas = [s.color.a for s in e.shapes]
    assert alphas[0] == pytest.approx(1.0) and alphas[0] > alphas[1] > alphas[2] > 0.0
    (pose,) = entities_for(Pose(robot="r1", seq=10, stamp=1.0, x=5.0, y=6.0, theta_rad=0.3))
    assert pose.id == "robot/estimate" and _kinds(pose) == {"cylinder": 1, "arrow": 1}
    feats = Features(robot="r1", seq=10, stamp=1.0, objects=(
        Feature(center=(1.0, 1.0), endpoints=((0.0, 0.0), (2.0, 2.0)), slope=1.0),))
    (f,) = entities_for(feats)
    assert f.id == "features" and f.shapes[0].points == ((0.0, 0.0), (2.0, 2.0))


def test_what_is_not_drawn_gives_no_entities() -> None:
    scan = Scan(robot="r1", seq=0, stamp=0.0, ranges=np.full(3, np.inf),
                bearings_rad=np.zeros(3))
    assert entities_for(scan) == ()


def test_scene_update_encodes_every_entity_in_frame_world() -> None:
    msg = ObjectReport(robot="r1", seq=1, stamp=12.25, method="cba1", objects=(
        ReportedObject(center=(1.0, 2.0), label="dynamic", confidence=1.0),))
    ents = (*entities_for(msg), *entities_for(
        Pose(robot="r1", seq=1, stamp=12.25, x=0.0, y=0.0, theta_rad=0.0)))
    data = to_scene_update(ents).encode()
    assert data.count(b"world") == 2
    assert b"perception/cba1" in data and b"robot/estimate" in data
    assert to_scene_update([]).encode() == b""


def test_topic_is_the_zenoh_key_with_a_slash() -> None:
    assert topic_for(keys.tracks("r2")) == "/dynobs/r2/perception/fused/tracks"
    assert topic_for(keys.perception("sta")) in [*viz.fixed_topics("r1"),
                                                  "/dynobs/r1/perception/sta/objects"]


# ---------------------------------------------------------------------------- the process


def test_viewer_serves_scene_updates_of_zenoh_messages_and_stops_on_sigint() -> None:
    tracks = Tracks(robot="r1", seq=5, stamp=0.5, methods=("mba",), tracks=(
        Track(id=7, label="dynamic", confidence=0.9, votes={"mba": "dynamic"},
              position=(120.0, 200.0), velocity=(3.0, 0.0), covariance=COV, state="confirmed"),))
    report = ObjectReport(robot="r1", seq=5, stamp=0.5, method="mba", objects=(
        ReportedObject(center=(120.0, 200.0), label="dynamic", confidence=0.9),))
    seen: list[str] = []
    with router(PORT) as session, process(
        ["-m", "deploy.viz", "--connect", endpoint(PORT), "--robot", "r1", "--port", "0"]
    ) as proc:
        lines = output_lines(proc)
        ws_port = int(wait_line(lines, r"foxglove server on ws://127\.0\.0\.1:(\d+)", seen,
                                 30.0).group(1))
        assert wait_until(lambda: viz.SERVICE in alive_services(session, "r1", 0.5), 30.0), (
            "".join(seen))
        ws = WebSocket(ws_port)
        try:
            assert "101" in ws.status, ws.status
            frames = ws.frames()
            info = next_json(frames, "serverInfo")
            assert info["name"] == "dynobs r1"
            adv = next_json(frames, "advertise")
            by_topic = {c["topic"]: c for c in adv["channels"]}
            assert set(viz.fixed_topics("r1")) <= set(by_topic)
            tracks_channel = by_topic[topic_for(keys.tracks("r1"))]
            assert tracks_channel["schemaName"] == "foxglove.SceneUpdate"
            ws.send_text(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": tracks_channel["id"]}]}))
            session.put(keys.tracks("r1"), b"\xc1 not msgpack")
            # The server forwards only once it has handled the subscribe: publish until the
            # first update arrives, counting what was sent.
            ws.sock.settimeout(0.5)
            sent, data = 0, b""
            deadline = time.monotonic() + 15.0
            while not data and time.monotonic() < deadline:
                session.put(keys.tracks("r1"), encode(tracks))
                sent += 1
                with contextlib.suppress(TimeoutError):
                    data = next_data(ws.frames(), 1)
            ws.sock.settimeout(10.0)
            assert b"world" in data and b"tracks" in data and b"7 confirmed" in data
            # A classifier's first report advertises its own topic.
            session.put(keys.perception("mba", "r1"), encode(report))
            adv = next_json(ws.frames(), "advertise")
            assert [c["topic"] for c in adv["channels"]] == ["/dynobs/r1/perception/mba/objects"]
        finally:
            ws.close()

        def viz_status() -> dict[str, Any]:
            replies = query_json(session, keys.admin(viz.SERVICE, "status", "r1"), 1.0)
            return dict(next(iter(replies.values()), {}))

        assert wait_until(lambda: viz_status().get("scene_updates") == sent + 1, 10.0), (
            "".join(seen))
        st = viz_status()
        assert st["keys"]["dynobs/r1/**"]["rejected"] == 1
        assert st["port"] == ws_port
        proc.send_signal(signal.SIGINT)
        wait_line(lines, rf"published {sent + 1} scene updates on 6 topics", seen, 15.0)
        assert proc.wait(timeout=15.0) == 0, "".join(seen)
        assert wait_until(lambda: viz.SERVICE not in alive_services(session, "r1", 0.5), 10.0)


def test_viewer_refuses_a_taken_port() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with process(["-m", "deploy.viz", "--connect", endpoint(PORT + 1), "--port",
                      str(port)]) as proc:
            out, _ = proc.communicate(timeout=30.0)
    assert proc.returncode == 2, out
    assert f"cannot serve on 127.0.0.1:{port}" in out


# ---------------------------------------------------------------------------- dynobs run --viz


def test_dynobs_run_viz_starts_the_viewer_before_the_simulator_and_stops_it() -> None:
    port = 27532
    with process(["-m", "deploy", "run", "sim/scenarios/paper/fig7.toml", "--methods", "mba",
                  "--no-score", "--viz", "--viz-port", "0", "--listen", endpoint(port)]) as proc:
        log = output(proc, 120.0)
    assert proc.returncode == 0, log
    started = log.index("foxglove server on ws://127.0.0.1:")
    assert started < log.index("fig7: 12 samples published"), log
    m = re.search(r"viz \| INFO dynobs\.viz: published (\d+) scene updates on 6 topics", log)
    assert m, log
    # Per sample: truth, pose, points, features, mba's report, tracks. The viewer is stopped
    # once the simulator is done, so the last sample may still have been in its inbox.
    assert 5 * 11 <= int(m.group(1)) <= 6 * 12, log
    assert "error" not in log.lower(), log


def test_dynobs_run_refuses_a_bad_viz_port(capsys: pytest.CaptureFixture[str]) -> None:
    from deploy import cli

    assert cli.main(["run", "--viz", "--viz-port", "70000"]) == 2
    assert "viz_port: must be 0..65535, got 70000" in capsys.readouterr().err
