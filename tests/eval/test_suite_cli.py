"""``dynobs eval --suite`` runs the held-out protocol's suites (docs/evaluation.md)."""

from __future__ import annotations

import pytest

from deploy.evaluate import main
from sim.families import FAMILIES


@pytest.mark.parametrize("suite", [*FAMILIES, "dev"])
def test_eval_runs_a_family_or_dev_suite(suite: str, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    assert main(["--suite", suite, "--count", "1", "--methods", "kf"]) == 0
    out = capsys.readouterr().out
    assert "1 scenarios" in out and out.splitlines()[2].startswith("kf")


@pytest.mark.parametrize("args", [["--suite", "test", "--count", "3"],
                                  ["--suite", "dev", "--seed", "5"],
                                  ["--suite", "paper", "--seed", "1000"]])
def test_eval_refuses_a_count_or_seed_a_suite_cannot_take(
        args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*args, "--methods", "kf"]) == 2
    assert "--suite" in capsys.readouterr().err
