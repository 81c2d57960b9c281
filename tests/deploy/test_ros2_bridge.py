"""The ROS 2 bridge over rmw_zenoh (issue #15): a ROS 2 robot in, ROS 2 topics out.

Formats checked here follow ros2/rmw_zenoh, rolling branch, ``rmw_zenoh_cpp/src/detail/``
(the same formats ship in Jazzy's rmw_zenoh_cpp from 0.2.4, after PR #601):

- ``liveliness_utils.cpp`` at commit 3411fdec149fe0c932f24d4d79ef908eb81d7482: data key
  ``<domain>/<topic without leading slash>/<pkg>::msg::dds_::<Name>_/RIHS01_<sha256 hex>``;
  liveliness token ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/
  <namespace>/<node name>[/<topic>/<type>/<hash>/<qos>]`` with ``/`` in names as ``%`` and the
  QoS as ``qos_to_keyexpr`` writes it (6 ``:``-separated groups, defaults left empty); the
  GID is XXH3-128 of the token, low 64 bits then high, little-endian.
- ``attachment_helpers.cpp`` at commit 534747dca92adf15e1b1b975123037ca278db5ba: the
  attachment is zenoh-ext serialisation of int64 sequence number, int64 source timestamp
  (ns) and ``std::array<uint8_t, 16>`` GID (a length-prefixed sequence); here it is built and
  read back with ``zenoh.ext`` itself, independently of the bridge's code.
- ``rmw_publisher_data.cpp`` at commit 3e19ec730c529035a648aec80c0ae0a056943b8c: the payload
  is the CDR of the message with its encapsulation header (``rosbags`` serialises it here);
  sequence numbers start at 1.

The inputs test runs the real service processes (bridge with ``--inputs``, odometry,
features, mba, fusion) on Zenoh loopback, publishes a moving robot's LaserScan and Odometry
the way an rmw_zenoh publisher does, and decodes the bridge's outputs with ``rosbags``.
"""

from __future__ import annotations

import math
import queue
import re
import time
from typing import Any

import numpy as np
import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from zenoh.ext import Int64, UInt8, z_deserialize, z_serialize

from protocol import keys
from services.ros2_bridge import msgdefs, rmw_zenoh
from tests.transport.helpers import endpoint, output, process, router, wait_until
from transport.session import alive_services, query_json

INPUTS_PORT = 27701
RUN_PORT = 27702
SPEED_M_S = 0.5
HEADING = math.radians(30.0)
START = (1.0, 2.0)
PERIOD_S = 0.1
SCANS = 14
OBSTACLES = [(4.0, 3.5, 0.3), (2.0, 5.0, 0.4), (5.0, 1.0, 0.3)]
WALKER = (3.0, 5.5, 0.25, 0.6)  # x, y, radius, vx m/s (moving along x)

KEY = re.compile(r"^0/(?P<topic>.+)/(?P<type>[a-z_0-9]+::msg::dds_::[A-Za-z0-9]+_)/"
                 r"(?P<hash>RIHS01_[0-9a-f]{64})$")


def _store() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msgdefs.OBSTACLE_MSG, msgdefs.OBSTACLE))
    store.register(get_types_from_msg(msgdefs.OBSTACLE_ARRAY_MSG, msgdefs.OBSTACLE_ARRAY))
    return store


STORE = _store()
T = STORE.types


def _dds(msgtype: str) -> str:
    pkg, _msg, name = msgtype.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def _ros_key(topic: str, msgtype: str) -> str:
    return f"0/{topic.strip('/')}/{_dds(msgtype)}/{STORE.hash_rihs01(msgtype)}"


def _attachment(seq: int, gid: bytes) -> bytes:
    data = z_serialize((Int64(seq), Int64(time.time_ns()), [UInt8(b) for b in gid]))
    return bytes(data.to_bytes())


def _header(t: float, frame: str) -> Any:
    sec = int(t)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id=frame)


def _pose_at(k: int) -> tuple[float, float, float]:
    d = SPEED_M_S * PERIOD_S * k
    return START[0] + d * math.cos(HEADING), START[1] + d * math.sin(HEADING), HEADING


def _scan(k: int, t: float) -> Any:
    x, y, yaw = _pose_at(k)
    angles = np.radians(np.arange(-90.0, 90.5, 1.0))
    ranges = np.full(angles.size, np.inf)
    walker = (WALKER[0] + WALKER[3] * PERIOD_S * k, WALKER[1], WALKER[2])
    for cx, cy, r in [*OBSTACLES, walker]:
        for i, a in enumerate(angles):
            dx, dy = math.cos(yaw + a), math.sin(yaw + a)
            fx, fy = x - cx, y - cy
            b = fx * dx + fy * dy
            disc = b * b - (fx * fx + fy * fy - r * r)
            if disc >= 0.0:
                hit = -b - math.sqrt(disc)
                if 0.0 < hit < ranges[i]:
                    ranges[i] = hit
    return T["sensor_msgs/msg/LaserScan"](
        header=_header(t, "laser"), angle_min=float(angles[0]), angle_max=float(angles[-1]),
        angle_increment=math.radians(1.0), time_increment=0.0, scan_time=PERIOD_S,
        range_min=0.05, range_max=8.0, ranges=ranges.astype(np.float32),
        intensities=np.zeros(0, dtype=np.float32))


def _odom(k: int, t: float) -> Any:
    x, y, yaw = _pose_at(k)
    vec = T["geometry_msgs/msg/Vector3"]
    return T["nav_msgs/msg/Odometry"](
        header=_header(t, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
            linear=vec(x=SPEED_M_S, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))


def _tokens(session: Any) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0)
            if r.ok is not None]


def _parse_token(token: str) -> dict[str, str]:
    parts = token.split("/")
    names = ["admin", "domain", "zid", "nid", "id", "kind", "enclave", "namespace", "node",
             "topic", "type", "hash", "qos"]
    return dict(zip(names, parts, strict=False))


def _qos_groups(qos: str) -> list[str]:
    return qos.split(":")


# ---------------------------------------------------------------------------- pure formats


def test_formats_agree_with_rmw_zenoh() -> None:
    who = rmw_zenoh.NodeIdentity(domain=3, zid="1f2e", node_id=0, name="dynobs_bridge")
    assert who.node_token() == "@ros2_lv/3/1f2e/0/0/NN/%/%/dynobs_bridge"
    msgtype = msgdefs.ODOMETRY
    token = who.entity_token(4, "MP", "/dynobs/odom", _dds(msgtype), STORE.hash_rihs01(msgtype),
                             rmw_zenoh.qos_string())
    assert token == ("@ros2_lv/3/1f2e/0/4/MP/%/%/dynobs_bridge/%dynobs%odom/"
                     f"nav_msgs::msg::dds_::Odometry_/{STORE.hash_rihs01(msgtype)}/::,10:,:,:,,")
    # keyexpr_to_qos needs 6 groups; history then depth; defaults (reliable, volatile) empty.
    assert _qos_groups(rmw_zenoh.qos_string()) == ["", "", ",10", ",", ",", ",,"]
    assert rmw_zenoh.qos_string(depth=42) == "::,:,:,:,,"
    assert rmw_zenoh.qos_string(reliable=False, transient_local=True).startswith("2:1:")
    assert rmw_zenoh.topic_key(0, "/dynobs/odom", _dds(msgtype), "RIHS01_x") == (
        "0/dynobs/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_x")
    gid = rmw_zenoh.gid_of(token)
    digest = xxhash.xxh3_128_intdigest(token.encode())
    assert gid[:8] == (digest & (2**64 - 1)).to_bytes(8, "little")
    assert gid[8:] == (digest >> 64).to_bytes(8, "little")
    data = rmw_zenoh.attachment(7, 123_456_789, gid)
    seq, stamp, back = z_deserialize(tuple[Int64, Int64, list[UInt8]], zenoh.ZBytes(data))
    assert (int(seq), int(stamp), bytes(int(b) for b in back)) == (7, 123_456_789, gid)
    assert rmw_zenoh.parse_attachment(data) == (7, 123_456_789, gid)
    assert msgdefs.type_hash("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    for bad in ("scan", "/scan/", "//scan", "/sc an"):
        with pytest.raises(ValueError, match="topic"):
            rmw_zenoh.check_topic(bad)


# ---------------------------------------------------------------------------- the processes


def _service(module: str, port: int, *args: str) -> list[str]:
    return ["-m", module, "--connect", endpoint(port), "--robot", "r1", *args]


def test_pipeline_runs_on_a_ros2_robot_through_the_bridge() -> None:
    got: queue.SimpleQueue[tuple[str, bytes, bytes | None]] = queue.SimpleQueue()
    services = {
        "ros2": _service("services.ros2_bridge.node", INPUTS_PORT, "--inputs", "--set",
                         "sample_period_s=0.1"),
        "odometry": _service("services.odometry.node", INPUTS_PORT, "--start", "0,0,0"),
        "features": _service("services.features.node", INPUTS_PORT),
        "mba": _service("services.classifiers.node", INPUTS_PORT, "--method", "mba"),
        "fusion": _service("services.fusion.node", INPUTS_PORT),
    }
    with router(INPUTS_PORT) as session, \
            process(services["ros2"]) as bridge, process(services["odometry"]) as p1, \
            process(services["features"]) as p2, process(services["mba"]) as p3, \
            process(services["fusion"]) as p4:
        procs = [bridge, p1, p2, p3, p4]
        up = wait_until(lambda: set(services) <= alive_services(session, "r1", 0.5), 60.0, 0.2)
        assert up, "\n".join(output(p, 1.0) for p in procs)
        session.declare_subscriber("0/dynobs/**", lambda s: got.put((
            str(s.key_expr), s.payload.to_bytes(),
            s.attachment.to_bytes() if s.attachment is not None else None)))
        scan_key = _ros_key("/scan", "sensor_msgs/msg/LaserScan")
        odom_key = _ros_key("/odom", "nav_msgs/msg/Odometry")
        scan_pub = session.declare_publisher(scan_key)
        odom_pub = session.declare_publisher(odom_key)
        gid = bytes(range(16))
        scan_pub.put(b"\x00\x01 not CDR", attachment=_attachment(1, gid))  # counted, skipped
        received: list[tuple[str, bytes, bytes | None]] = []

        def odom_outputs() -> int:
            while True:
                try:
                    received.append(got.get_nowait())
                except queue.Empty:
                    break
            return sum(1 for k, _p, _a in received if "/dynobs/odom/" in k)

        t0 = 1_700_000_000.0
        for k in range(SCANS):
            t = t0 + k * PERIOD_S
            odom_pub.put(bytes(STORE.serialize_cdr(_odom(k, t), "nav_msgs/msg/Odometry")),
                         attachment=_attachment(k + 1, gid))
            scan_pub.put(bytes(STORE.serialize_cdr(_scan(k, t), "sensor_msgs/msg/LaserScan")),
                         attachment=_attachment(k + 2, gid))
            # The robot's next scan once dynobs answered this one (the pipeline's own pace).
            assert wait_until(lambda k=k: odom_outputs() >= k + 1, 20.0), (
                k, "\n".join(output(p, 1.0) for p in procs))

        def complete() -> bool:  # every scan's report and tracks through the bridge too
            odom_outputs()
            return all(sum(1 for key, _p, _a in received if f"/{topic}/" in key) >= SCANS
                       for topic in ("dynobs/mba/markers", "dynobs/obstacles"))

        assert wait_until(complete, 30.0), "\n".join(output(p, 1.0) for p in procs)
        tokens = _tokens(session)
        status = next(iter(query_json(session, keys.admin("ros2", "status", "r1"), 2.0).values()))
    _check_outputs(received, tokens, status)


def _check_outputs(received: list[tuple[str, bytes, bytes | None]], tokens: list[str],
                   status: dict[str, Any]) -> None:
    by_topic: dict[str, list[tuple[str, Any, tuple[int, int, bytes]]]] = {}
    for key, payload, att in received:
        m = KEY.match(key)
        assert m, key
        topic, msgtype = "/" + m["topic"], m["type"].replace("::msg::dds_::", "/msg/")[:-1]
        assert m["hash"] == STORE.hash_rihs01(msgtype), key
        assert att is not None, f"{key}: no attachment"
        seq, stamp, gid = z_deserialize(tuple[Int64, Int64, list[UInt8]], zenoh.ZBytes(att))
        by_topic.setdefault(topic, []).append((
            msgtype, STORE.deserialize_cdr(payload, msgtype),
            (int(seq), int(stamp), bytes(int(b) for b in gid))))
    assert {"/dynobs/odom", "/dynobs/mba/markers", "/dynobs/tracks/markers",
            "/dynobs/obstacles"} <= set(by_topic), sorted(by_topic)
    assert "/scan" not in by_topic and "/tf" not in by_topic  # the robot has its own

    publishers = {p["topic"]: p for p in map(_parse_token, tokens) if p.get("kind") == "MP"}
    subscriptions = {p["topic"]: p for p in map(_parse_token, tokens) if p.get("kind") == "MS"}
    nodes = [p for p in map(_parse_token, tokens) if p.get("kind") == "NN"]
    assert [(n["node"], n["namespace"], n["nid"] == n["id"]) for n in nodes] == [
        ("dynobs_bridge", "%", True)]
    assert {"%scan", "%odom"} <= set(subscriptions)
    for topic, items in by_topic.items():
        token_info = publishers["%" + topic.strip("/").replace("/", "%")]
        token = next(t for t in tokens if _parse_token(t) == token_info)
        assert token_info["type"] == _dds(items[0][0])
        assert token_info["hash"] == STORE.hash_rihs01(items[0][0])
        assert len(_qos_groups(token_info["qos"])) == 6
        seqs = [a[0] for _t, _m, a in items]
        assert seqs == list(range(1, len(seqs) + 1)), topic
        assert all(a[2] == rmw_zenoh.gid_of(token) and a[1] > 0 for _t, _m, a in items)

    odoms = [m for _t, m, _a in by_topic["/dynobs/odom"]]
    assert len(odoms) == SCANS
    for k, odom in enumerate(odoms):  # back in the robot's odom frame, metres and radians
        x, y, yaw = _pose_at(k)
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
        assert odom.pose.pose.position.x == pytest.approx(x, abs=1e-6)
        assert odom.pose.pose.position.y == pytest.approx(y, abs=1e-6)
        q = odom.pose.pose.orientation
        assert 2 * math.atan2(q.z, q.w) == pytest.approx(yaw, abs=1e-6)
        assert odom.header.stamp.sec == 1_700_000_000 + (k // 10)
    assert odoms[-1].twist.twist.linear.x == pytest.approx(SPEED_M_S, rel=0.05)
    markers = [m for _t, m, _a in by_topic["/dynobs/mba/markers"]]
    assert len(markers) == SCANS and all(m.markers[0].action == 3 for m in markers)
    assert any(len(m.markers) > 1 for m in markers)  # mba saw the obstacles
    obstacles = [m for _t, m, _a in by_topic["/dynobs/obstacles"]]
    assert all(o.header.frame_id == "odom" for o in obstacles)
    assert any(o.obstacles for o in obstacles)
    for array in obstacles:  # every obstacle near one of the world's objects, in odom
        for ob in array.obstacles:
            p = ob.polygon.points[0]
            near = [math.hypot(p.x - cx, p.y - cy) for cx, cy, _r in OBSTACLES]
            near.append(abs(p.y - WALKER[1]))
            assert min(near) < 0.8, (p.x, p.y)
    assert status["ros_rejected"] == {"/scan": 1}
    assert status["ros_received"]["/scan"] == SCANS


def test_dynobs_run_with_ros2_publishes_the_simulated_robot() -> None:
    """``dynobs run --with ros2``: the bridge is a service of the graph; with a simulated robot
    it also publishes the scan and ``/tf``. A probe joins the run's router (``--wait-for``, so
    the simulator starts only once the probe listens) and collects the rmw_zenoh keys."""
    seen: queue.SimpleQueue[str] = queue.SimpleQueue()
    with process(["-m", "deploy", "run", "sim/scenarios/paper/fig7.toml", "--methods", "mba",
                  "--no-score", "--with", "ros2", "--wait-for", "probe",
                  "--listen", endpoint(RUN_PORT)]) as proc:
        session = wait_until(lambda: _try_client(RUN_PORT), 60.0, 0.2)
        assert session is not None, output(proc, 1.0)
        try:
            session.declare_subscriber("0/**", lambda s: seen.put(str(s.key_expr)))
            token = session.liveliness().declare_token(keys.alive("probe", "r1"))
            log = output(proc, 120.0)
            token.undeclare()
        finally:
            session.close()
    assert proc.returncode == 0, log
    assert re.search(r"^\s*ros2 \|", log, re.M), log  # the bridge ran as a service of the run
    ros_keys: set[str] = set()
    while not seen.empty():
        ros_keys.add(seen.get())
    topics = {"/" + m["topic"] for m in map(KEY.match, ros_keys) if m}
    assert {"/scan", "/tf", "/dynobs/odom", "/dynobs/mba/markers", "/dynobs/tracks/markers",
            "/dynobs/obstacles"} <= topics, (topics, [ln for ln in log.splitlines()
                                                      if "ros2" in ln])


def test_the_bridge_is_opt_in_and_refuses_a_bad_command_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    from deploy import cli
    from deploy.graph import load_graph
    from deploy.run_plan import RunOptions, plan

    graph = load_graph()
    assert graph.service("ros2").opt_in
    assert "ros2" not in {s.name for s in plan(graph, RunOptions(), ["mba"])[0].services}
    ran = plan(graph, RunOptions(with_services=("ros2",)), ["mba"])[0]
    assert "ros2" in {s.name for s in ran.services}
    assert all("ros2" not in k for k in ran.lockstep_keys())  # nobody waits for ROS
    from deploy.host_plan import plan_host
    from deploy.launch_file import load_launch

    local = load_launch("deploy/launch/local.toml")
    assert "ros2" not in {s.name for s in plan_host(local, check_methods=False).local}
    host = plan_host(local, check_methods=False, with_services=("ros2",))  # launch --with ros2
    assert "ros2" in {s.name for s in host.local} and not host.warnings
    with pytest.raises(ValueError, match="'fusion' is not an opt-in service"):
        plan_host(local, check_methods=False, with_services=("fusion",))
    assert cli.main(["run", "--with", "nosuch"]) == 2
    assert "with: no such service(s) ['nosuch']" in capsys.readouterr().err
    for argv, message in ((["--domain", "300"], "domain: a ROS domain id is 0..232"),
                          (["--odom-topic", "odom"], "topic 'odom'"),
                          (["--px-per-m", "0"], "px_per_m")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["ros2", "bridge", *argv])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


def _try_client(port: int) -> Any:
    from transport.config import profile, to_zenoh

    try:
        return zenoh.open(to_zenoh(profile("client", connect=[endpoint(port)])))
    except Exception:  # the run's router is not up yet
        return None
