"""``dynobs launch`` warns, as ``dynobs run --listen`` does, when a host's router listens
beyond loopback without ``--secure`` (issue #16 item 6). Ports 28310-28311 are this file's
(nothing listens on them: the runs stop at the missing scenario, before any router)."""

from __future__ import annotations

from pathlib import Path

import pytest

from deploy import cli


def _launch_file(tmp: Path, listen: str) -> Path:
    path = tmp / "site.toml"
    path.write_text(f'scenario = "missing.toml"\n[host.lab]\nlisten = ["{listen}"]\n'
                    'services = ["simulator", "odometry", "features"]\n')
    return path


def test_a_launch_host_listening_beyond_loopback_without_secure_is_warned_about(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = _launch_file(tmp_path, "tcp/0.0.0.0:28310")
    assert cli.main(["launch", str(site)]) == 2  # the scenario is missing: nothing starts
    err = capsys.readouterr().err
    assert (f"warning: {site}: host.lab.listen tcp/0.0.0.0:28310 without --secure: other "
            "hosts can reach this router") in err, err
    assert err.index("without --secure") < err.index("missing.toml"), err  # warned first
    assert "Traceback" not in err


def test_a_loopback_launch_host_is_not_warned_about(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = _launch_file(tmp_path, "tcp/127.0.0.1:28311")
    assert cli.main(["launch", str(site)]) == 2
    err = capsys.readouterr().err
    assert "missing.toml" in err and "without --secure" not in err, err
