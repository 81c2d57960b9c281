"""deploy.status: the overload of each service on the run's status line and in the end table."""

from __future__ import annotations

from typing import Any

from deploy.status import overload_brief, overload_table, overload_text, status_line


def _status(service: str, depth: int, dropped: dict[str, int],
            latency: dict[str, Any] | None) -> dict[str, Any]:
    return {"service": service, "robot": "r1",
            "keys": {"dynobs/r1/perception/x/objects": {"published": 12, "rejected": 0}},
            "inbox_depth": depth, "inbox_peak": depth + 5,
            "inbox": {"depth": depth, "peak": depth + 5, "bytes": 2_000_000,
                      "peak_bytes": 3_500_000},
            "dropped": {"behind": 0, "inbox_samples": 0, "inbox_bytes": 0, "never_drop_bytes": 0,
                        "shutdown": 0,
                        **dropped},
            "latency_ms": latency}


SLOW = _status("cba1", 3, {"behind": 40, "inbox_bytes": 2},
               {"p50": 612.4, "p99": 980.0, "max": 1000.0, "n": 20, "window_s": 5.0})
QUIET = _status("kf", 0, {}, None)


def test_the_status_line_shows_only_what_there_is() -> None:
    assert overload_brief(SLOW) == " q3 drop 42 612/980ms"
    assert overload_brief(QUIET) == ""
    line = status_line({"a": SLOW, "b": QUIET}, 3.0)
    assert line == "[  3.0s] | cba1 12 q3 drop 42 612/980ms | kf 12"


def test_an_older_status_without_overload_fields_still_prints() -> None:
    old = {"service": "odometry", "keys": {"k": {"published": 1, "rejected": 0}}}
    assert status_line({"o": old}, 1.0) == "[  1.0s] | odometry 1"
    assert "0 (" not in overload_table({"o": old})


def test_the_end_table_and_the_status_command_line() -> None:
    rows = overload_table({"a": SLOW, "b": QUIET}).splitlines()
    assert rows[0].split() == ["service", "inbox", "peak", "dropped", "p50", "ms", "p99", "ms"]
    assert rows[1].split() == ["cba1", "3", "8", "42", "(behind", "40,", "inbox_bytes", "2)",
                               "612", "980"]
    assert rows[2].split() == ["kf", "0", "5", "0", "-", "-"]
    text = overload_text(SLOW)
    assert text.startswith("inbox 3 (peak 8, 2.00 MB, peak 3.50 MB)")
    assert "dropped behind 40 inbox_bytes 2" in text
    assert "latency p50 612 ms p99 980 ms (n 20, last 5 s)" in text
    assert "dropped 0" in overload_text(QUIET) and "latency" not in overload_text(QUIET)
