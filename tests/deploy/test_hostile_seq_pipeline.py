"""Issue #16 items 1 and 3 on a running pipeline: the probes' hostile seqs, robot ids, methods
and stamps, each shown with the three "Done when" criteria.

``dynobs run`` in real time (real service processes, the launcher's Zenoh router on
loopback), with the helpers of tests/deploy/test_budgets_pipeline.py. For each probe: every
scan published from 1 s after it on has its fused tracks, the rejection is counted in
``status``, and at the end every service's RSS is within 20 % of its baseline (these
messages are small: no receive high-water mark to allow for; the recorder, which keeps the
whole run, aside). Ports 28802-28803 are this
file's.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest

from deploy import cli
from protocol import Features, ObjectReport, Odometry, Scan, keys
from tests.deploy.test_budgets_pipeline import (
    RSS_SLACK,
    _hit,
    _rss,
    _Seqs,
    _statuses,
    _valid,
    probed_run,
)
from tests.protocol import hostile
from tests.transport.helpers import endpoint

FAR = 10**9
FUTURE_S = 10**6
"""A stamp this far (s) ahead of now: past services.runtime.STAMP_SKEW_S."""


def _msg(cls: type, seq: int, **fields: Any) -> bytes:
    """The ordinary message of `cls` (_valid) at `seq`, stamped now, with `fields` set."""
    raw = msgpack.unpackb(_valid(cls, seq), raw=False)
    raw.update({"stamp": time.time(), **fields})
    return msgpack.packb(raw)


@pytest.mark.timeout(150)
def test_hostile_seqs_robots_methods_and_stamps_leave_the_fused_rate_and_memory_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    port = 28802
    with probed_run(tmp_path, port) as run:
        s, scans, fused = run.session, run.scans, run.fused
        poses = _Seqs(s, keys.pose())
        baseline = _rss(_statuses(s))
        # One Features message at seq + 10^9: before, it stopped kf and latched fusion.
        _hit(s, [(keys.features(), _msg(Features, scans.last + FAR))], scans, fused)
        # kf's report at seq + 10^9, sent to fusion itself: before, such a report latched it.
        _hit(s, [(keys.perception("kf"), _msg(ObjectReport, scans.last + FAR, method="kf"))],
             scans, fused)
        # One Odometry + Scan pair at seq + 10^9: before, it stopped every stage.
        _hit(s, [(keys.odom(), _msg(Odometry, scans.last + FAR)),
                 (keys.scan(), _msg(Scan, scans.last + FAR))], scans, fused)
        # One seq-0 Odometry + Scan pair: before, the pose went back to the start.
        reset_at = time.monotonic()
        _hit(s, [(keys.odom(), _msg(Odometry, 0)), (keys.scan(), _msg(Scan, 0))],
             scans, fused)
        # A report naming another robot on r1's key of a live method: before, fused.
        _hit(s, [(keys.perception("kf"),
                  _msg(ObjectReport, scans.last + 2, robot="r2", method="kf"))],
             scans, fused)
        # A report from a made-up method: before, fused into 50 of 60 messages.
        _hit(s, [(keys.perception("madeup"),
                  _msg(ObjectReport, scans.last + 2, method="madeup"))], scans, fused)
        # A far-future stamp (on a scan whose seq is long done): before, not even counted.
        _hit(s, [(keys.scan(), _msg(Scan, scans.last - 20, stamp=time.time() + FUTURE_S))],
             scans, fused)
        # A window spanning 10^9 samples: before, cba1 grew from 97 MB to 5.2 GB in 6 s.
        _hit(s, [(keys.points(), hostile.window(hostile.time_span_rows(scans.last + 2),
                                                scans.last + 2))], scans, fused)
        after = _statuses(s)
        rss = _rss(after)
        capsys.readouterr()
        assert cli.main(["status", "--connect", endpoint(port)]) == 0
        text = capsys.readouterr().out
    assert set(after) >= {"kf", "mba", "cba1", "cba2", "fusion", "features", "odometry"}, (
        run.log)
    seq_in = {name: st["seq_inputs"] for name, st in after.items() if "seq_inputs" in st}
    for name in ("kf", "mba"):  # the Features message, then the Scan of the pair
        assert seq_in[name]["ahead"].get("features") == 1, (name, seq_in[name])
    assert seq_in["odometry"]["ahead"] == {"odom": 1, "scan": 1}, seq_in["odometry"]
    # late: the seq-0 pair, and the far-stamped scan; no restart, no pose seq 0 after it
    assert seq_in["odometry"]["late"] == {"odom": 1, "scan": 2}, seq_in["odometry"]
    assert seq_in["odometry"]["restarts"] == 0
    assert 0 not in poses.since(reset_at), poses.since(reset_at)[:5]
    assert seq_in["features"]["ahead"]["scan"] == 1, seq_in["features"]
    by = after["fusion"]["keys"][keys.perception("*")]["rejected_by"]
    assert by == {"ahead": 1, "robot": 1, "unknown_method": 1}, by
    for name in ("odometry", "features"):
        assert after[name]["keys"][keys.scan()]["far_stamps"] == 1, (name, after[name]["keys"])
    # dynobs status shows them too
    assert re.search(r"perception/\*/objects .* ahead 1  robot 1  unknown_method 1", text), text
    assert re.search(r"odometry: .*seq_inputs=\{'late': \{'odom': 1, 'scan': 2\}", text), text
    # The recorder is left out: it keeps every sample of the run for the score
    # (deploy/recorder.py), so its memory grows with the run, probes or not.
    rows = {name: (baseline[name], rss[name]) for name in baseline if name != "recorder"}
    print("RSS KiB (baseline, after the probes):", rows)
    for name, (base, end) in rows.items():
        assert end <= base * (1 + RSS_SLACK), (name, rows)
