"""``dynobs replay --bag`` publishes a recording's scans as the bag source does (issue #11):
seq from 0, stamp = the header stamp, ranges in px (20 px/m)."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from protocol import Scan, decode, keys
from services.bag.reader import read_scans
from transport.session import router_session

PORT = 7951


def test_replay_bag_publishes_every_scan_in_px(positive_1: Path) -> None:
    got: list[Scan] = []
    lock = threading.Lock()
    session = router_session(f"tcp/127.0.0.1:{PORT}")
    try:
        def on(sample: object) -> None:
            with lock:
                got.append(decode(sample.payload.to_bytes(), expected=Scan))  # type: ignore[attr-defined]

        session.declare_subscriber(keys.scan(), on)
        done = subprocess.run(
            [sys.executable, "-m", "deploy", "replay", "--bag", str(positive_1), "--fast",
             "--scans", "10:15", "--connect", f"tcp/127.0.0.1:{PORT}"],
            capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
    finally:
        session.close()
    expected = read_scans(positive_1, "right_scan", 20.0, 10, 15)
    assert [m.seq for m in got] == [0, 1, 2, 3, 4]
    assert [m.stamp for m in got] == [s.stamp_s for s in expected]
    np.testing.assert_array_equal(got[2].ranges, expected[2].scan.ranges_px)
