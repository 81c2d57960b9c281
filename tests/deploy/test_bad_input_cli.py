"""Issue #16 item 6: the CLI's bad-input paths end in a message and exit 2, never a traceback.

Ports 27850-27859 are this file's.
"""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest

from deploy import cli
from deploy.record import McapLog
from deploy.secure import open_listen_warning
from protocol import keys
from protocol.messages import MAX_ARRAY_LEN
from sim import scenario as sc
from tests.transport.helpers import endpoint, output, process

REPO = Path(__file__).resolve().parents[2]
FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
BAD_ROBOTS = ("a/b", "*", "r 1")


def _commands(tmp: Path, robot: str) -> list[list[str]]:
    mcap = str(tmp / "x.mcap")
    return [
        ["status", robot],
        ["echo", "sim/scan", "--robot", robot],
        ["swap", robot, "mba", "--to", "kf"],
        ["stop", robot, "mba"],
        ["run", str(FIG18), "--robot", robot],
        ["record", mcap, "--robot", robot],
        ["replay", mcap, "--robot", robot],
        ["render", mcap, "--robot", robot],
        ["export", mcap, "--ros2", str(tmp / "bag"), "--robot", robot],
        ["launch", "--robot", robot],
        ["secrets", "init", str(tmp / "s"), "--robot", robot],
    ]


@pytest.mark.parametrize("robot", BAD_ROBOTS)
def test_a_bad_robot_id_is_a_message_and_exit_2_on_every_command(
    robot: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv in _commands(tmp_path, robot):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"robot id {robot!r}" in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "s").exists()  # nothing was done


def test_status_refuses_a_negative_timeout(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("-1", "0", "nan", "x"):
        with pytest.raises(SystemExit) as exc:
            cli.main(["status", "--timeout-s", bad])
        assert exc.value.code == 2
        assert "--timeout-s" in capsys.readouterr().err


def test_scenario_limits_match_the_wire_and_name_the_key() -> None:
    # A PointWindow holds 5 samples' echoes as rows: 5 * MAX_BEAMS rows fit one array.
    assert sc.MAX_BEAMS * 5 <= MAX_ARRAY_LEN
    with pytest.raises(ValueError, match="count: at most 40000"):
        sc.SensorSpec(count=10**8)
    sc.SensorSpec(count=sc.MAX_BEAMS, cone_deg=0.0)
    base = sc.load_scenario(FIG18)
    with pytest.raises(ValueError, match="samples: at most 1000000"):
        sc.Scenario(**{**base.__dict__, "samples": 10**12})


def test_run_and_eval_refuse_a_scenario_beyond_the_limits_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    # Before: samples = 10^12 was accepted, and 10^8 beams took over 5 GB before sample 0.
    text = FIG18.read_text()
    many = tmp_path / "many_samples.toml"
    many.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 1000000000000", text))
    wide = tmp_path / "many_beams.toml"
    wide.write_text(text.replace("[robot]", "[sensor]\ncount = 100000000\ncone_deg = 0.0\n\n"
                                 "[robot]", 1))
    cases = [(many, "samples: at most 1000000, got 1000000000000"),
             (wide, "sensor.count: at most 40000 beams")]
    for path, why in cases:
        for argv in (["run", str(path), "--listen", "tcp/127.0.0.1:27852"],
                     ["eval", "--scenario", str(path)]):
            code: int | str | None
            try:  # run returns its status, eval's argument check exits
                code = cli.main(argv)
            except SystemExit as exc:
                code = exc.code
            assert code == 2, argv
            err = capsys.readouterr().err
            assert f"{path}: {why}" in err and "Traceback" not in err, (argv, err)


def test_open_listen_warns_only_beyond_loopback_without_secure(tmp_path: Path) -> None:
    for loopback in ("tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447"):
        assert open_listen_warning(loopback, None) is None
    for open_ in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/myhost:7447"):
        warning = open_listen_warning(open_, None)
        assert warning is not None and "without --secure" in warning
        assert open_listen_warning(open_, tmp_path) is None


def test_run_record_into_a_missing_folder_fails_before_anything_starts(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "run.mcap"
    with process(["-m", "deploy", "run", str(FIG18), "--listen", "tcp/0.0.0.0:27851",
                  "--record", str(missing)]) as proc:
        log = output(proc, 60.0)
    assert proc.returncode == 2, log
    assert f"no folder {missing.parent}" in log and "Traceback" not in log
    assert "without --secure" in log  # the listen warning came first
    assert "dynobs run: fig18" not in log  # the start line: nothing was started


def test_run_on_a_port_in_use_says_so() -> None:
    port = 27850
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        with process(["-m", "deploy", "run", str(FIG18), "--listen", endpoint(port)]) as proc:
            log = output(proc, 60.0)
    assert proc.returncode == 2, log
    assert "the port is in use" in log and "Traceback" not in log


def test_replay_refuses_a_flipped_byte_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    payload = bytes(range(256)) * 8
    with McapLog(path, robot="r1") as mcap:
        for i in range(20):
            mcap.write(keys.scan(), payload, 1_000 + i, 1_000 + i)
    data = bytearray(path.read_bytes())
    at = data.index(payload) + 100  # inside a message of a chunk (chunks are uncompressed)
    data[at] ^= 0x01
    path.write_bytes(bytes(data))
    with process(["-m", "deploy", "replay", str(path), "--connect", endpoint(27852),
                  "--fast"]) as proc:
        log = output(proc, 60.0)
    assert proc.returncode == 2, log
    assert str(path) in log and "crc" in log.lower() and "Traceback" not in log, log
