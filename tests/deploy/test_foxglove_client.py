"""The live viewer seen by ``@foxglove/ws-protocol``'s standard client (issue #15).

``FoxgloveClient`` (npm ``@foxglove/ws-protocol``, over ``ws``, the client Lichtblick and
older Foxglove builds use) connects to ``python -m deploy.viz`` with the
``foxglove.websocket.v1`` subprotocol, lists the channels, subscribes to the fused tracks'
``foxglove.SceneUpdate`` and the scan's ``foxglove.LaserScan`` and decodes both with the
schemas the server advertised (``protobufjs`` from the FileDescriptorSet, as Foxglove does).
The npm packages are installed by the test into a cached folder under the system temp dir;
the test skips only when ``node`` is absent.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from deploy import viz
from protocol import Pose, Scan, Track, Tracks, encode, keys
from tests.deploy.viewer_client import WebSocket, next_json, output_lines, wait_line
from tests.transport.helpers import endpoint, output, process, router, wait_until
from transport.session import alive_services

PORT = 27705
PACKAGES = ("@foxglove/ws-protocol@0.8.0", "ws@8.23.3", "protobufjs@8.8.1")
COV = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))

CLIENT_JS = r"""
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, ...wanted] = process.argv.slice(2);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
ws.on("upgrade", (res) => console.log(JSON.stringify(
  { event: "upgrade", protocol: res.headers["sec-websocket-protocol"] })));
const client = new FoxgloveClient({ ws });
const channels = new Map();
const subs = new Map();
const pending = new Set(wanted);
// JSON has no Infinity: a no-echo range travels as the string "Infinity".
const show = (obj) => console.log(JSON.stringify(
  obj, (_k, v) => (typeof v === "number" && !Number.isFinite(v) ? String(v) : v)));
client.on("serverInfo", (info) => show({ event: "serverInfo", name: info.name }));
client.on("error", (e) => { console.log(JSON.stringify({ event: "error", error: String(e) })); });
client.on("advertise", (list) => {
  for (const ch of list) {
    channels.set(ch.id, ch);
    console.log(JSON.stringify({ event: "channel", topic: ch.topic, schemaName: ch.schemaName,
                                 encoding: ch.encoding, schemaEncoding: ch.schemaEncoding }));
    if (pending.has(ch.topic) && ![...subs.values()].some((c) => c.topic === ch.topic)) {
      const set = descriptor.FileDescriptorSet.decode(Buffer.from(ch.schema, "base64"));
      const type = protobuf.Root.fromDescriptor(set).lookupType(ch.schemaName);
      subs.set(client.subscribe(ch.id), { topic: ch.topic, type });
    }
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const sub = subs.get(subscriptionId);
  if (!sub || !pending.has(sub.topic)) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const msg = sub.type.toObject(sub.type.decode(bytes), { longs: Number, defaults: true });
  show({ event: "message", topic: sub.topic, schemaName: sub.type.fullName, message: msg });
  pending.delete(sub.topic);
  if (pending.size === 0) { client.close(); process.exit(0); }
});
setTimeout(() => { console.log(JSON.stringify({ event: "timeout", pending: [...pending] }));
                   process.exit(3); }, 60000);
"""


def _npm_folder() -> Path:
    """The npm packages, installed once into a folder kept under the system temp dir."""
    folder = Path(tempfile.gettempdir()) / "dynobs-test-npm" / "foxglove-ws-protocol-0.8.0"
    if (folder / "node_modules" / "@foxglove" / "ws-protocol" / "package.json").is_file() and (
            folder / "node_modules" / "protobufjs" / "package.json").is_file():
        return folder
    npm = shutil.which("npm")
    assert npm is not None, "node is installed but npm is not"
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--prefix", str(folder),
                           *PACKAGES], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return folder


def test_foxglove_client_lists_channels_and_decodes_scene_and_scan() -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    folder = _npm_folder()
    script = folder / "client.js"
    script.write_text(CLIENT_JS)
    scan = Scan(robot="r1", seq=3, stamp=0.3,
                ranges=np.array([10.0 + k if k % 5 else math.inf for k in range(24)]),
                bearings_rad=np.radians((np.arange(24) - 11) * 15.0), cone_rad=math.radians(10),
                max_range=100.0, sensor_radius=5.0)
    pose = Pose(robot="r1", seq=3, stamp=0.3, x=200.0, y=40.0, theta_rad=math.pi / 2)
    tracks = Tracks(robot="r1", seq=3, stamp=0.3, methods=("mba",), tracks=(
        Track(id=7, label="dynamic", confidence=0.9, votes={"mba": "dynamic"},
              position=(120.0, 200.0), velocity=(3.0, 0.0), covariance=COV, state="confirmed"),))
    scene_topic = viz.topic_for(keys.tracks("r1"))
    scan_topic = viz.topic_for(keys.scan("r1"))
    seen: list[str] = []
    with router(PORT) as session, process(
        ["-m", "deploy.viz", "--connect", endpoint(PORT), "--robot", "r1", "--port", "0"]
    ) as proc:
        lines = output_lines(proc)
        ws_port = int(wait_line(lines, r"foxglove server on ws://127\.0\.0\.1:(\d+)", seen,
                                 30.0).group(1))
        assert wait_until(lambda: viz.SERVICE in alive_services(session, "r1", 0.5), 30.0)
        # The scan's channel is advertised with the first scan: publish one before connecting.
        session.put(keys.scan("r1"), encode(scan))
        client = subprocess.Popen([node, str(script), f"ws://127.0.0.1:{ws_port}", scene_topic,
                                   scan_topic], cwd=folder, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        try:
            # Keep publishing until the client has subscribed and decoded both.
            while client.poll() is None:
                for key, msg in ((keys.scan("r1"), scan), (keys.pose("r1"), pose),
                                 (keys.tracks("r1"), tracks)):
                    session.put(key, encode(msg))
                time.sleep(0.1)
            out = client.stdout.read() if client.stdout else ""
        finally:
            if client.poll() is None:
                client.kill()
            client.wait(timeout=10)
        proc.send_signal(signal.SIGINT)
        log = output(proc, 15.0)
    assert client.returncode == 0, out + "".join(seen) + log
    events = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    upgrade = next(e for e in events if e["event"] == "upgrade")
    assert upgrade["protocol"] == "foxglove.websocket.v1"
    assert next(e for e in events if e["event"] == "serverInfo")["name"] == "dynobs r1"
    channels = {e["topic"]: e for e in events if e["event"] == "channel"}
    assert set(viz.fixed_topics("r1")) <= set(channels)
    assert channels[scene_topic]["schemaName"] == "foxglove.SceneUpdate"
    assert channels[scan_topic]["schemaName"] == "foxglove.LaserScan"
    assert channels["/dynobs/r1/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert {c["encoding"] for c in channels.values()} == {"protobuf"}
    messages = {e["topic"]: e["message"] for e in events if e["event"] == "message"}
    scene = messages[scene_topic]
    entity = scene["entities"][0]
    assert entity["id"] == "tracks" and entity["frameId"] == "world"
    sphere = entity["spheres"][0]
    assert sphere["pose"]["position"]["x"] == pytest.approx(120.0 / 20)  # metres
    assert sphere["pose"]["position"]["y"] == pytest.approx(200.0 / 20)
    assert [t["text"] for t in entity["texts"]] == ["7 confirmed"]
    laser = messages[scan_topic]
    assert laser["frameId"] == "base_link"
    assert laser["startAngle"] == pytest.approx(math.radians(-165))
    assert laser["endAngle"] == pytest.approx(math.radians(180))
    ranges = laser["ranges"]
    assert len(ranges) == 24
    for k, r in enumerate(ranges):  # metres from the robot centre: rim + range, / px_per_m
        if k % 5:
            assert r == pytest.approx((10.0 + k + 5.0) / 20.0), k
        else:
            assert r == "Infinity", k


def test_viz_linger_keeps_the_viewer_up_after_the_run_until_ctrl_c() -> None:
    """``dynobs run --viz --viz-linger``: the run finishes, the viewer keeps serving (its
    token stays, a client still gets the server's hello) until SIGINT, then exit 0."""
    port = 27706
    with process(["-m", "deploy", "run", "sim/scenarios/paper/fig7.toml", "--methods", "mba",
                  "--no-score", "--viz", "--viz-port", "0", "--viz-linger",
                  "--listen", endpoint(port)]) as proc:
        lines = output_lines(proc)
        seen: list[str] = []
        ws_port = int(wait_line(lines, r"foxglove server on ws://127\.0\.0\.1:(\d+)", seen,
                                 120.0).group(1))
        # The launcher's "run done" and the simulator's last log line come in either order.
        wait_line(lines, r"run done; the viewer stays up until Ctrl-C", seen, 120.0)
        if not any("fig7: 12 samples published" in line for line in seen):
            wait_line(lines, r"fig7: 12 samples published", seen, 60.0)
        assert proc.poll() is None

        ws = WebSocket(ws_port, protocol="foxglove.websocket.v1")
        try:
            assert "101" in ws.status, ws.status
            assert next_json(ws.frames(), "serverInfo")["name"] == "dynobs r1"
        finally:
            ws.close()
        assert proc.poll() is None  # still up
        proc.send_signal(signal.SIGINT)
        wait_line(lines, r"viz \| INFO dynobs\.viz: published \d+ scene updates", seen, 60.0)
        code = proc.wait(timeout=60.0)
    assert code == 0, "".join(seen)
