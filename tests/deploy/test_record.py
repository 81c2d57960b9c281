"""``dynobs record`` / ``dynobs replay`` (design §8): the MCAP format, real processes over
loopback (ports 27430-27433, used by no other test), and ``dynobs run --record`` (the session's
recorded fig3b run, tests/deploy/conftest.py)."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from mcap.reader import make_reader

from deploy import cli
from deploy.record import McapLog, RecordedMessage, RecordingError, read_recording
from deploy.replay import reroot, schedule
from protocol import decode, keys
from tests.deploy.conftest import FIG3B_SAMPLES, RecordedRun
from tests.transport.helpers import (
    client,
    endpoint,
    output,
    process,
    router,
    service_status,
    wait_until,
)

RECORD_PORT = 27430
REPLAY_PORT = 27431
KILL_PORT = 27433

EVERY_BYTE = bytes(range(256))


def _token_up(session: Any, service: str, robot: str = keys.DEFAULT_ROBOT) -> bool:
    return any(r.ok is not None
               for r in session.liveliness().get(keys.alive(service, robot), timeout=0.5))


def _taken(session: Any, robot: str = "r1", queued: bool = False) -> int:
    """How many messages the recorder of `robot` has taken from its inbox (its status's
    ``received`` over every key), with `queued` also those waiting in it."""
    reply = service_status(session, "record", robot)
    taken = sum(c.get("received", 0) for c in reply.get("keys", {}).values())
    return taken + (reply.get("inbox_depth", 0) if queued else 0)


def test_mcap_log_round_trips_bytes_times_and_channels(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    scan, points = keys.scan("r7"), keys.points("r7")
    written = [
        (scan, EVERY_BYTE, 3_000, 2_500),
        (points, b"", 1_000, 1_000),
        (scan, msgpack.packb({"v": 1, "seq": 1}), 2_000, 1_900),
        (points, b"\x00" * 70_000, 4_000, 3_999),
    ]
    with McapLog(path, robot="r7") as log:
        for w in written:
            log.write(*w)
        assert log.counts == {scan: 2, points: 2}
    assert log.closed
    with pytest.raises(ValueError, match="closed"):
        log.write(scan, b"x", 5_000, 5_000)

    got = list(read_recording(path))
    expected = sorted((RecordedMessage(*w) for w in written), key=lambda m: m.log_ns)
    assert got == expected  # log_time order, payload bytes and both times exact

    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "" and header.library.startswith("dynobs ")
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {scan, points}
        for c in channels.values():
            assert (c.message_encoding, c.schema_id, c.metadata) == ("msgpack", 0, {"robot": "r7"})
        assert summary.statistics is not None
        assert summary.statistics.message_count == 4
        seqs = [(ch.topic, m.sequence) for _s, ch, m in reader.iter_messages(log_time_order=False)]
        assert seqs == [(scan, 0), (points, 0), (scan, 1), (points, 1)]
        meta = list(reader.iter_metadata())
    assert [m.name for m in meta] == ["dynobs"]
    assert meta[0].metadata["robot"] == "r7"
    assert meta[0].metadata["keyexpr"] == "dynobs/r7/**"
    assert meta[0].metadata["started_utc"].endswith("+00:00")


def test_read_recording_names_the_file_it_refuses(tmp_path: Path) -> None:
    good = tmp_path / "good.mcap"
    with McapLog(good) as log:
        log.write(keys.scan(), b"abc", 1, 1)
    whole = good.read_bytes()
    cases = {
        tmp_path / "missing.mcap": None,
        tmp_path / "garbage.mcap": b"not an mcap file at all" * 4,
        tmp_path / "truncated.mcap": whole[:20],  # cut inside the header: no chunk
        tmp_path / "empty.mcap": b"",
    }
    for path, data in cases.items():
        if data is not None:
            path.write_bytes(data)
        with pytest.raises(RecordingError, match=re.escape(str(path))):
            list(read_recording(path))
    # Cut after its one chunk (the summary and footer lost): the message is recovered.
    half = tmp_path / "half.mcap"
    half.write_bytes(whole[: len(whole) // 2])
    assert [(m.key, m.payload) for m in read_recording(half)] == [(keys.scan(), b"abc")]


def test_replay_schedule_keeps_order_and_spacing_divided_by_speed() -> None:
    msgs = [RecordedMessage(keys.scan("r1"), bytes([i]), 1_000_000_000 + i * 500_000_000, 0)
            for i in range(3)]
    now = [100.0]
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        now[0] += s

    sent: list[tuple[str, bytes, float]] = []
    counts = schedule(msgs, lambda k, p: sent.append((k, p, now[0])), speed=2.0, robot="r9",
                      clock=lambda: now[0], sleep=sleep)
    assert [(k, p) for k, p, _ in sent] == [(keys.scan("r9"), bytes([i])) for i in range(3)]
    assert [t - 100.0 for _, _, t in sent] == pytest.approx([0.0, 0.25, 0.5])
    assert counts == {keys.scan("r9"): 3}
    sleeps.clear()
    schedule(msgs, lambda k, p: None, speed=None, clock=lambda: now[0], sleep=sleep)
    assert sleeps == []
    assert reroot("dynobs/r1/perception/kf/objects", "r2") == "dynobs/r2/perception/kf/objects"
    assert reroot("other/key", "r2") == "other/key"


def test_record_process_keeps_every_message_when_terminated(tmp_path: Path) -> None:
    """SIGTERM while recording: exit 0 and a complete file with every message, in order.

    Afterwards the file is replayed (re-rooted, at 20x) into a subscriber: the payloads
    arrive byte-identical and in order."""
    path = tmp_path / "run.mcap"
    n = 300
    sent = [(keys.scan() if i % 3 else keys.points(), msgpack.packb({"seq": i}) + EVERY_BYTE)
            for i in range(n)]
    with router(RECORD_PORT) as session, process(
        ["-m", "deploy", "record", str(path), "--connect", endpoint(RECORD_PORT), "--robot", "r1"]
    ) as proc:
        assert wait_until(lambda: _token_up(session, "record"), 30.0, 0.1), output(proc, 1)
        block = zenoh.CongestionControl.BLOCK  # the default (DROP) loses some on a busy machine
        for key, payload in sent:
            session.put(key, payload, congestion_control=block)
            # Control-plane traffic is not part of the recording.
            session.put(keys.admin("simulator", "status"), b"{}", congestion_control=block)
        # Stopped once every message (and every control-plane one) is queued or written.
        assert wait_until(lambda: _taken(session, queued=True) >= 2 * n, 30.0), _taken(session)
        os.killpg(proc.pid, signal.SIGTERM)
        log = output(proc, 20.0)
    assert proc.returncode == 0, log
    assert f"{n} messages on 2 channels written to {path}" in log, log
    assert f"{keys.scan()}: {n - n // 3}" in log and f"{keys.points()}: {n // 3}" in log, log
    got = list(read_recording(path))
    assert [(m.key, m.payload) for m in got] == sent
    for m in got:  # publish time = the Zenoh stamp (timestamping is on), close to receive time
        assert m.publish_ns != m.log_ns and abs(m.publish_ns - m.log_ns) < 5e9

    arrived: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
    with router(REPLAY_PORT), client(REPLAY_PORT) as sub:
        sub.declare_subscriber(f"{keys.robot_prefix('r2')}/**", lambda s: arrived.put(
            (str(s.key_expr), s.payload.to_bytes(), time.monotonic())))
        with process(["-m", "deploy", "replay", str(path), "--connect", endpoint(REPLAY_PORT),
                      "--robot", "r2", "--speed", "20"]) as rep:
            log = output(rep, 30.0)
        assert rep.returncode == 0, log
        assert f"{n} of {n} messages from {path} published on 2 keys" in log, log
        wait_until(lambda: arrived.qsize() >= n, 5.0)
    back = [arrived.get() for _ in range(arrived.qsize())]
    assert [(k, p) for k, p, _ in back] == [(reroot(k, "r2"), p) for k, p in sent]
    # The pacing (spacing / speed) is checked with an injected clock in
    # test_replay_schedule_keeps_order_and_spacing_divided_by_speed: this recording spans a
    # few ms, so its replay's wall-clock spacing at 20x would be a timing test.


def test_a_killed_recorders_file_gives_back_its_complete_chunks(tmp_path: Path) -> None:
    """SIGKILL while recording (no chance to finish the file): every chunk the recorder had
    completed is still read back, a prefix of what was sent, byte for byte and in order; only
    the chunk being filled is lost."""
    path = tmp_path / "killed.mcap"
    n = 400
    sent = [(keys.scan(), msgpack.packb({"seq": i}) + bytes(range(256)) * 4) for i in range(n)]
    with router(KILL_PORT) as session, process(
        ["-m", "deploy", "record", str(path), "--connect", endpoint(KILL_PORT), "--robot", "r1"]
    ) as proc:
        assert wait_until(lambda: _token_up(session, "record"), 30.0, 0.1), output(proc, 1)
        for key, payload in sent:  # BLOCK: zenoh's default (DROP) loses some on a busy machine
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        # Killed once the recorder has taken every message from its inbox (its status says so),
        # not after a fixed wait: on CI's 2 cores 0.5 s once saw only 186 of 400 written.
        assert wait_until(lambda: _taken(session) >= n, 30.0, 0.1), _taken(session)
        time.sleep(0.3)  # the last one taken is written (a few µs) well within this
        os.killpg(proc.pid, signal.SIGKILL)
        output(proc, 10.0)
    got = list(read_recording(path))
    # 400 kB sent in 64 kB chunks: all but the last, unfinished one come back.
    assert n - 80 <= len(got) < n
    assert [(m.key, m.payload) for m in got] == sent[: len(got)]


def test_dynobs_run_record_writes_every_sample_of_every_stage(
    fig3b_recording: RecordedRun,
) -> None:
    # `dynobs run fig3b --record FILE` (default methods): tests/deploy/conftest.py's, made
    # once per session and drawn by test_render too.
    path, log = fig3b_recording.path, fig3b_recording.log
    methods = re.search(r"methods ([^,]+(?:, [^,]+)*), lockstep", log)
    assert methods is not None, log
    names = methods.group(1).split(", ")
    assert names and names != ["none"], log
    counts = Counter(m.key for m in read_recording(path))
    for key in (keys.scan(), keys.points(), *(keys.perception(m) for m in names)):
        assert counts[key] == FIG3B_SAMPLES, (key, counts)
    assert not [k for k in counts if is_control(k)], counts
    for m in read_recording(path):  # every recorded payload is a message of the protocol
        assert decode(m.payload).seq in range(FIG3B_SAMPLES)


def is_control(key: str) -> bool:
    return "/admin/" in key or "/alive/" in key


def test_replay_of_a_bad_file_exits_2_naming_it(tmp_path: Path) -> None:
    bad = {
        tmp_path / "missing.mcap": None,
        tmp_path / "truncated.mcap": b"\x89MCAP0\r\n" + b"\x00" * 40,
        tmp_path / "garbage.mcap": b"garbage" * 10,
    }
    with contextlib.ExitStack() as stack:
        procs = {}
        for path, content in bad.items():
            if content is not None:
                path.write_bytes(content)
            # In parallel: each process pays for importing every subcommand's module.
            procs[path] = stack.enter_context(process(
                ["-m", "deploy", "replay", str(path), "--connect", endpoint(REPLAY_PORT)]))
        for path, proc in procs.items():
            log = output(proc, 30.0)
            assert proc.returncode == 2, log
            assert str(path) in log and "Traceback" not in log, log


def test_record_to_an_unusable_path_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for path in (tmp_path / "no/such/dir/x.mcap", tmp_path):
        assert cli.main(["record", str(path), "--connect", endpoint(RECORD_PORT)]) == 2
        assert str(path) in capsys.readouterr().err
