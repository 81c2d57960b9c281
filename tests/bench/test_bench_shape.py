"""`dynobs bench` produces its documented JSON shape (the figures themselves are not asserted:
timings belong to the bench, not to the tests)."""

from __future__ import annotations

import json
from pathlib import Path

from bench.pipeline import bare_plan, realtime_section
from deploy import cli
from deploy.graph import load_graph
from protocol import keys

PORT = 7930
"""This file's loopback ports: 7930 (the real graph) and 7932 (the bare graph)."""


def test_bench_json_has_the_documented_shape(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    code = cli.main(["bench", "--quick", "--no-pipeline", "--methods", "kf,mba",
                     "--samples", "6", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert set(doc) == {"spine", "compute", "scaling", "codec", "cli", "pipeline", "real_scans",
                        "targets"}
    for sensor in ("sonar24", "laser360"):
        assert set(doc["compute"][sensor]) == {"kf", "mba"}
        for figures in doc["compute"][sensor].values():
            assert set(figures) == {"p50_ms", "p99_ms"}
        assert set(doc["spine"][sensor]) == {"map_builder", "features"}
    for fit in doc["scaling"].values():
        assert fit["beams"] == [24, 90, 360] and len(fit["p50_ms"]) == 3
        assert isinstance(fit["exponent"], float)
    # Every message type the graph publishes, decoded and encoded beside plain msgpack.
    assert set(doc["codec"]) == {"Scan", "Odometry", "GroundTruth", "Pose", "PointWindow",
                                 "Features", "ObjectReport", "Tracks"}
    for c in doc["codec"].values():
        assert {"bytes", "decode_us", "unpackb_us", "decode_ratio", "encode_us", "packb_us",
                "encode_ratio"} <= set(c)
    assert doc["cli"]["help_s"] > 0
    names = {t["name"] for t in doc["targets"]}
    assert {"mba sonar24 p99", "kf scaling exponent", "Tracks decode / msgpack.unpackb",
            "dynobs --help s"} <= names
    assert all(isinstance(t["pass"], bool) for t in doc["targets"])


def test_the_bare_graph_waits_for_what_each_service_waits_for() -> None:
    graph = load_graph().expand(["sta", "kf"])
    sizes = {keys.scan(): 561, keys.tracks(): 987}
    ran = {"simulator", "odometry", "features", "sta", "kf", "fusion", "controller"}
    plan = bare_plan(graph, sizes, period_s=0.1, samples=10, only=ran)
    assert set(plan) == ran  # the processes the real run started, no other
    assert plan["simulator"]["source"] == {"period_s": 0.1, "samples": 10}
    assert [n for n, p in plan.items() if p["source"]] == ["simulator"]
    assert set(plan["sta"]["waits"]) == {keys.scan(), keys.pose()}
    assert set(plan["kf"]["waits"]) == {keys.features()}
    assert set(plan["fusion"]["waits"]) == {keys.perception("sta"), keys.perception("kf")}
    assert set(plan["controller"]["waits"]) == {keys.tracks(), keys.pose(), keys.features()}
    assert plan["odometry"]["waits"] == [keys.odom(), keys.scan()] or set(
        plan["odometry"]["waits"]) == {keys.odom(), keys.scan()}
    assert plan["simulator"]["outputs"][keys.scan()] == 561  # the recorded size
    assert plan["fusion"]["outputs"] == {keys.tracks(): 987}


def test_realtime_runs_the_graph_and_the_bare_graph_side_by_side() -> None:
    # 30 samples: the CPU window is samples 20-25 (WARMUP, TAIL), then the swap's 40; only
    # the shape is asserted, which needs a non-empty window.
    rt = realtime_section(["kf"], samples=30, port=PORT, compute_ms={"kf": 0.1})
    graph, bare = rt["graph"], rt["bare"]
    processes = {"launcher", "simulator", "odometry", "features", "kf", "fusion", "controller"}
    for side in (graph, bare):
        assert {"e2e_p50_ms", "e2e_p99_ms", "dropped", "cpu_ms_per_sample", "rss_mb",
                "rss_total_mb"} <= set(side)
        assert set(side["cpu_ms_per_sample"]) == processes
        assert set(side["rss_mb"]) == processes
        assert all(v > 0 for v in side["rss_mb"].values())
    assert set(rt["per_process"]) == processes
    # Every service's compute as its node measured it (CPU seconds in its core, same window);
    # the in-process figure passed in beside it.
    assert {n for n, p in rt["per_process"].items() if p["compute_from"] == "node"} == (
        processes - {"launcher"})
    assert rt["per_process"]["kf"]["in_process_compute_ms"] == 0.1
    assert all(p["overhead_ms"] is not None for n, p in rt["per_process"].items()
               if n != "launcher")
    assert set(rt["graph"]["compute_p99_ms"]) == {"kf", "fusion"}  # as the nodes report it
    assert {"sim/scan", "map/points", "perception/kf/objects", "control/cmd_vel"} <= set(
        rt["payload_bytes"])
    swap = rt["swap"]
    assert swap is not None and swap["from"] == "kf" and swap["exit"] == 0
    assert swap["effect_s"] is not None  # the fused tracks named the new method
