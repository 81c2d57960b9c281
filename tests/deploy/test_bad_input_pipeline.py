"""Bad input on every input key of a running pipeline: rejected, counted, and it keeps going.

``dynobs run`` in real time with one classifier; once data flows, a client publishes three
kinds of bad payload on every key some service subscribes to: bytes that are not msgpack,
msgpack that is not a message of the key's type (a map missing its fields), and a ``Scan``
whose ranges hold a NaN. Every subscriber must count them as rejected in its status, and the
feature extractor must keep publishing afterwards.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from protocol import Scan, encode, keys
from tests.deploy.test_run import _open_client
from tests.transport.helpers import REPO, endpoint, output, process, wait_until
from transport.session import alive_services, query_json

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
INPUT_KEYS = {
    # key -> the services of this run that subscribe to it
    keys.scan(): ("odometry", "features"),
    keys.odom(): ("odometry",),
    keys.pose(): ("mba",),
    keys.points(): ("features",),
    keys.features(): ("mba",),
}


def _bad_payloads() -> list[bytes]:
    nan_scan = Scan(
        robot="r1", seq=1, stamp=0.0, ranges=np.array([1.0, 2.0]), bearings_rad=np.zeros(2)
    )
    raw = msgpack.unpackb(encode(nan_scan), raw=False)
    raw["ranges"] = [1.0, float("nan")]
    return [b"\xc1\xc1 not msgpack", msgpack.packb({"v": 1, "type": "Pose"}), msgpack.packb(raw)]


def test_garbage_on_every_input_key_is_counted_and_the_pipeline_keeps_producing(
    tmp_path: Path,
) -> None:
    port = 27470
    scenario = tmp_path / "long.toml"
    scenario.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 60", FIG18.read_text()))
    features_seq: list[int] = []
    lock = threading.Lock()

    def on_features(sample: Any) -> None:
        with lock:
            features_seq.append(msgpack.unpackb(sample.payload.to_bytes(), raw=False)["seq"])

    with process(["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "mba",
                  "--listen", endpoint(port), "--wait-for", "probe"]) as proc:
        s = wait_until(lambda: _open_client(port), 30.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        try:
            s.declare_subscriber(keys.features(), on_features)
            token = s.liveliness().declare_token(keys.alive("probe"))
            assert wait_until(lambda: len(features_seq) >= 3, 30.0), output(proc, 1.0)
            for key in INPUT_KEYS:
                pub = s.declare_publisher(key)
                for payload in _bad_payloads():
                    pub.put(payload)
                pub.undeclare()
            with lock:
                injected_at = max(features_seq)
            time.sleep(1.0)
            statuses = {
                name: query_json(s, keys.admin(name, "status"), 2.0).get(keys.admin(name))
                for name in alive_services(s)
            }
            with lock:
                after = [q for q in features_seq if q > injected_at]
            token.undeclare()
            log = output(proc, 90.0)
        finally:
            s.close()
    assert proc.returncode == 0, log
    for key, services in INPUT_KEYS.items():
        for name in services:
            status = statuses.get(name)
            assert status is not None, (name, sorted(statuses))
            rejected = status["keys"][key]["rejected"]
            assert rejected >= len(_bad_payloads()), (name, key, status["keys"][key])
    assert len(after) >= 5, "the feature extractor stopped producing after the bad input"
