"""`dynobs bench` produces the issue #7 JSON shape (the figures themselves are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

from deploy import cli


def test_bench_json_has_the_documented_shape(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    code = cli.main(["bench", "--quick", "--no-pipeline", "--methods", "kf,mba",
                     "--samples", "6", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert set(doc) == {"spine", "compute", "scaling", "pipeline", "targets"}
    for sensor in ("sonar24", "laser360"):
        assert set(doc["compute"][sensor]) == {"kf", "mba"}
        for figures in doc["compute"][sensor].values():
            assert set(figures) == {"p50_ms", "p99_ms"}
        assert set(doc["spine"][sensor]) == {"map_builder", "features"}
    for fit in doc["scaling"].values():
        assert fit["beams"] == [24, 90, 360] and len(fit["p50_ms"]) == 3
        assert isinstance(fit["exponent"], float)
    names = {t["name"] for t in doc["targets"]}
    assert {"mba sonar24 p99", "kf scaling exponent"} <= names
    assert all(isinstance(t["pass"], bool) for t in doc["targets"])
