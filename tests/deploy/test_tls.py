"""The secure multi-host profile: ``[tls]`` launch files, ``--make-certs`` and mutual TLS.

The profile's fragments, the launch file's checks and the certificates are tested without a
network; two router sessions in this process (loopback ports 7870 and 7871, this file's)
show that mutual TLS links routers holding certificates of one CA and refuses a router with
another CA's certificate or with none. The end-to-end tests run the shipped
``deploy/launch/two-host-tls.toml`` (its addresses moved to 192.0.2.21/.22, TEST-NET-1
addresses no other test uses) in two network namespaces of their own, like
``test_multihost.py``; they need root and ``ip netns`` and clean up whatever happens.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy import cli
from deploy.host_plan import plan_host
from deploy.launch_file import DEFAULT_TLS_LOCAL, LaunchError, load_launch, parse_launch
from deploy.tls import TlsError, TlsFiles, make_certs, parse_hosts
from tests.deploy.netns import counts, launch_in, stop, veth_pair
from tests.deploy.test_multihost import short_scenario
from tests.transport.helpers import REPO, wait_until
from transport.config import PROFILES, host_router, profile, to_zenoh

TWO_HOST_TLS = REPO / "deploy/launch/two-host-tls.toml"
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"
METHODS = ("sta", "mba", "cba1", "cba2")
PORT_A, PORT_B = 7870, 7871
ROBOT_IP, BASE_IP = "192.0.2.21", "192.0.2.22"
TLS_KEYS = ("root_ca_certificate", "listen_certificate", "listen_private_key",
            "connect_certificate", "connect_private_key")


def tls_data(**tls: Any) -> dict[str, Any]:
    return {
        "scenario": str(FIG27),
        "tls": {"ca": "certs/ca.pem", "cert": "certs/{host}.pem", "key": "certs/{host}.key",
                **tls},
        "host": {
            "robot": {"listen": ["tls/192.0.2.1:7447"],
                      "services": ["simulator", "odometry", "features"]},
            "base": {"listen": ["tls/192.0.2.2:7447"],
                     "services": ["classifier:mba", "fusion", "controller"]},
        },
    }


def copy_launch(directory: Path, robot_ip: str = ROBOT_IP, base_ip: str = BASE_IP) -> Path:
    """The shipped TLS launch file, unchanged but for its hosts' addresses and an absolute
    scenario path, in `directory` (so its ``certs/`` paths resolve there)."""
    text = TWO_HOST_TLS.read_text()
    for old, new in (("tls/192.0.2.1:7447", f"tls/{robot_ip}:7447"),
                     ("tls/192.0.2.2:7447", f"tls/{base_ip}:7447"),
                     ('"../../sim/scenarios/paper/fig27.toml"', json.dumps(str(FIG27)))):
        assert old in text, old
        text = text.replace(old, new)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / TWO_HOST_TLS.name
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ the profile

def test_the_tls_profile_demands_certificates_both_ways_and_names_the_files(
    tmp_path: Path,
) -> None:
    files = TlsFiles(tmp_path / "ca.pem", tmp_path / "robot.pem", tmp_path / "robot.key")
    frag = host_router(["tls/192.0.2.1:7447", DEFAULT_TLS_LOCAL], ["tls/192.0.2.2:7447"],
                       tls=files)
    assert frag["listen/endpoints"] == ["tls/192.0.2.1:7447", "tcp/127.0.0.1:7448"]
    assert frag["connect/endpoints"] == ["tls/192.0.2.2:7447"]
    prefix = "transport/link/tls/"
    assert frag[prefix + "enable_mtls"] is True
    assert frag[prefix + "verify_name_on_connect"] is True
    assert frag[prefix + "close_link_on_expiration"] is True
    assert frag[prefix + "root_ca_certificate"] == str(files.ca)
    for side in ("listen", "connect"):  # the same identity whether it dials or is dialled
        assert frag[f"{prefix}{side}_certificate"] == str(files.cert)
        assert frag[f"{prefix}{side}_private_key"] == str(files.key)
    # Still a host router: retried forever, never scouting.
    assert frag["connect/timeout_ms"] == -1 and frag["scouting/multicast/enabled"] is False
    conf = json.loads(to_zenoh(frag).get_json("transport/link/tls"))  # keys zenoh knows
    assert conf["enable_mtls"] is True and conf["listen_certificate"] == str(files.cert)
    assert PROFILES["host-router-tls"]["scouting/gossip/enabled"] is False
    plain = host_router(["tcp/192.0.2.1:7447"])
    assert not any(k.startswith(prefix) for k in plain)


# -------------------------------------------------------------------------- the launch file

def test_the_shipped_tls_file_links_the_hosts_over_tls_and_services_over_loopback(
    tmp_path: Path,
) -> None:
    launch = load_launch(TWO_HOST_TLS)
    assert launch.tls is not None
    certs = TWO_HOST_TLS.parent / "certs"
    assert launch.tls.ca == certs / "ca.pem"  # relative to the launch file
    assert launch.tls.files("base") == TlsFiles(certs / "ca.pem", certs / "base.pem",
                                                certs / "base.key")
    assert launch.host("robot").connect == ("tls/192.0.2.2:7447",)
    assert launch.host("base").connect == ("tls/192.0.2.1:7447",)

    path = copy_launch(tmp_path)
    assert cli.main(["launch", str(path), "--make-certs", str(tmp_path / "certs")]) == 0
    robot = plan_host(load_launch(path), "robot", check_methods=False)
    assert robot.router["listen/endpoints"] == [f"tls/{ROBOT_IP}:7447", DEFAULT_TLS_LOCAL]
    assert robot.router["connect/endpoints"] == [f"tls/{BASE_IP}:7447"]
    assert robot.router["transport/link/tls/listen_certificate"] == str(
        tmp_path / "certs/robot.pem")
    for spec in robot.local:  # the host's own services (and recorder) stay on loopback tcp
        cmd = robot.command(spec)
        assert cmd[cmd.index("--connect") + 1] == DEFAULT_TLS_LOCAL, cmd
    assert robot.local_endpoint == DEFAULT_TLS_LOCAL
    with pytest.raises(LaunchError, match="--connect: endpoint: 'tcp/192.0.2.9:7447': .*tls/"):
        plan_host(load_launch(path), "robot", connect=["tcp/192.0.2.9:7447"],
                  check_methods=False)


@pytest.mark.parametrize(
    ("mutate", "key", "reason"),
    [
        (lambda d: d["tls"].pop("key"), "tls.key", "required"),
        (lambda d: d["tls"].update(password="x"), "tls.password", "unknown key"),
        (lambda d: d.update(tls="certs"), "tls", "expected a table"),
        (lambda d: d["tls"].update(ca="certs/{host}-ca.pem"), "tls.ca", "one CA"),
        (lambda d: d["tls"].update(local="tcp/192.0.2.1:7448"), "tls.local", "loopback"),
        (lambda d: d["tls"].update(local="tls/127.0.0.1:7448"), "tls.local", "loopback"),
        (lambda d: d["host"]["base"].update(listen=["tcp/192.0.2.2:7447"]),
         "host.base.listen[0]", "over tls/ only"),
        (lambda d: d["host"]["base"].update(connect=["tcp/192.0.2.1:7447"]),
         "host.base.connect[0]", "over tls/ only"),
        (lambda d: d.pop("tls"), "host.robot.listen[0]", "need a [tls] table"),
        (lambda d: d["host"]["base"].update(listen=["tls/0.0.0.0:7448"],
                                            connect=["tls/192.0.2.1:7447"]),
         "host.base.listen[0]", "port 7448 of tls.local"),
    ],
)
def test_a_bad_tls_table_is_refused_naming_the_file_and_the_key(
    mutate: Any, key: str, reason: str
) -> None:
    data = tls_data()
    mutate(data)
    with pytest.raises(LaunchError) as err:
        parse_launch(data, "site.toml")
    message = str(err.value)
    assert message.startswith(f"site.toml: {key}: "), message
    assert reason in message, message


def test_missing_or_unusable_certificate_files_stop_the_launch_before_it_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = copy_launch(tmp_path)
    certs = tmp_path / "certs"
    argv = ["launch", str(path), "--host", "base", "--scenario", str(FIG27),
            "--start-timeout-s", "1"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"{path} (host base): tls.ca: cannot read {certs / 'ca.pem'}" in err, err
    assert "No such file" in err and "router listening" not in err

    assert cli.main(["launch", str(path), "--make-certs", str(certs),
                     "--hosts", "robot"]) == 0
    capsys.readouterr()
    # The base has the CA but no certificate of its own.
    assert cli.main(argv) == 2
    assert f"tls.cert: cannot read {certs / 'base.pem'}" in capsys.readouterr().err
    (certs / "base.pem").mkdir()  # unreadable as a file (root reads any mode, not a dir)
    (certs / "base.key").write_text("not a key\n")
    assert cli.main(argv) == 2
    assert f"tls.cert: cannot read {certs / 'base.pem'}" in capsys.readouterr().err
    (certs / "base.pem").rmdir()
    shutil.copy(certs / "robot.pem", certs / "base.pem")
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"tls.key: {certs / 'base.key'} is not a PEM private key" in err, err
    # A readable key others may read is used, with a warning.
    shutil.copy(certs / "robot.key", certs / "base.key")
    (certs / "base.key").chmod(0o644)
    plan = plan_host(load_launch(path), "base", check_methods=False)
    assert any("base.key is readable by other users" in w for w in plan.warnings)


# --------------------------------------------------------------------------- the certificates

def _openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True,
                          check=True).stdout


def test_make_certs_issues_each_host_a_certificate_for_its_address(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = copy_launch(tmp_path, robot_ip="192.0.2.1", base_ip="robot-base.example")
    certs = tmp_path / "certs"
    assert cli.main(["launch", str(path), "--make-certs", str(certs)]) == 0
    assert "keep" in capsys.readouterr().err
    assert sorted(p.name for p in certs.iterdir()) == [
        "base.key", "base.pem", "ca.key", "ca.pem", "robot.key", "robot.pem"]
    for name in ("ca.key", "robot.key", "base.key"):
        assert (certs / name).stat().st_mode & 0o777 == 0o600, name
    robot = _openssl("x509", "-in", str(certs / "robot.pem"), "-noout", "-text")
    assert "IP Address:192.0.2.1" in robot
    assert "TLS Web Server Authentication, TLS Web Client Authentication" in robot
    assert "CA:FALSE" in robot
    assert "DNS:robot-base.example" in _openssl("x509", "-in", str(certs / "base.pem"),
                                                "-noout", "-ext", "subjectAltName")
    verified = _openssl("verify", "-CAfile", str(certs / "ca.pem"), str(certs / "robot.pem"),
                        str(certs / "base.pem"))
    assert verified.count(": OK") == 2
    # The key belongs to the certificate.
    assert (_openssl("x509", "-in", str(certs / "robot.pem"), "-noout", "-pubkey")
            == _openssl("pkey", "-in", str(certs / "robot.key"), "-pubout"))

    # Never overwrites a host's certificate; adds a host with the same CA.
    assert cli.main(["launch", "--make-certs", str(certs), "--hosts", "robot=192.0.2.1"]) == 2
    assert "robot.pem exists" in capsys.readouterr().err
    ca_before = (certs / "ca.pem").read_bytes()
    assert cli.main(["launch", "--make-certs", str(certs),
                     "--hosts", "lab=192.0.2.30,lab=::1"]) == 0
    assert (certs / "ca.pem").read_bytes() == ca_before
    lab = _openssl("x509", "-in", str(certs / "lab.pem"), "-noout", "-ext", "subjectAltName")
    assert "192.0.2.30" in lab and "0:0:0:0:0:0:0:1" in lab
    assert ": OK" in _openssl("verify", "-CAfile", str(certs / "ca.pem"),
                              str(certs / "lab.pem"))


def test_make_certs_refuses_hosts_it_cannot_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    certs = tmp_path / "certs"
    assert cli.main(["launch", "--make-certs", str(certs), "--hosts", "robot"]) == 2
    assert "robot: no address; give robot=ADDRESS" in capsys.readouterr().err
    assert cli.main(["launch", "--make-certs", str(certs)]) == 2
    assert "give NAME=ADDRESS" in capsys.readouterr().err
    assert cli.main(["launch", str(copy_launch(tmp_path)), "--make-certs", str(certs),
                     "--hosts", "lab"]) == 2
    assert "the launch file has robot, base" in capsys.readouterr().err
    assert cli.main(["launch", "--make-certs", str(certs), "--hosts", "a=1.2.3.4",
                     "--add", "classifier:mba"]) == 2
    assert "--add do not go with it" in capsys.readouterr().err
    assert cli.main(["launch", "--hosts", "a=1.2.3.4", "--add", "classifier:mba"]) == 2
    assert "--hosts only goes with --make-certs" in capsys.readouterr().err
    assert not certs.exists()
    with pytest.raises(TlsError, match="'r b=192.0.2.1': a host name uses"):
        parse_hosts(["r b=192.0.2.1"])
    wildcard: dict[str, list[str]] = {"robot": []}  # a host that listens only on 0.0.0.0
    with pytest.raises(TlsError, match="robot: no address it can be reached at"):
        parse_hosts([], wildcard)
    (certs / "ca.pem").parent.mkdir()
    (certs / "ca.pem").write_text("")
    with pytest.raises(TlsError, match="ca.key is missing"):
        make_certs(certs, {"robot": ["192.0.2.1"]})


# ----------------------------------------------------- two routers in this process over TLS

def _router(files: TlsFiles, port: int, connect: int | None = None) -> Any:
    frag = host_router([f"tls/127.0.0.1:{port}"],
                       [f"tls/127.0.0.1:{connect}"] if connect else [], tls=files)
    return zenoh.open(to_zenoh(frag))


def _sees(session: Any, key: str, timeout_s: float) -> bool:
    return bool(wait_until(
        lambda: any(r.ok is not None for r in session.liveliness().get(key, timeout=0.3)),
        timeout_s, step_s=0.1))


@pytest.fixture(scope="module")
def loopback_certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two CAs, each with hosts a and b on 127.0.0.1."""
    root = tmp_path_factory.mktemp("tls")
    good, other = root / "good", root / "other"
    make_certs(good, {"a": ["127.0.0.1"], "b": ["127.0.0.1"]})
    make_certs(other, {"b": ["127.0.0.1"]})
    return good, other


def _files(directory: Path, host: str) -> TlsFiles:
    return TlsFiles(directory / "ca.pem", directory / f"{host}.pem", directory / f"{host}.key")


def test_routers_with_certificates_of_one_ca_link(loopback_certs: tuple[Path, Path]) -> None:
    good, _ = loopback_certs
    a = _router(_files(good, "a"), PORT_A)
    try:
        b = _router(_files(good, "b"), PORT_B, connect=PORT_A)
        try:
            token = b.liveliness().declare_token("dynobs/tls-test/alive/b")
            assert _sees(a, "dynobs/tls-test/alive/**", 5.0)
            token.undeclare()
        finally:
            b.close()
    finally:
        a.close()


def test_a_router_with_another_cas_certificate_or_none_is_refused(
    loopback_certs: tuple[Path, Path]
) -> None:
    good, other = loopback_certs
    a = _router(_files(good, "a"), PORT_A)
    try:
        rogue = _router(_files(other, "b"), PORT_B, connect=PORT_A)
        try:
            token = rogue.liveliness().declare_token("dynobs/tls-test/alive/rogue")
            assert not _sees(a, "dynobs/tls-test/alive/**", 3.0)
            assert list(a.info.routers_zid()) == [] and list(rogue.info.routers_zid()) == []
            token.undeclare()
        finally:
            rogue.close()
        # A client that trusts the CA but shows no certificate of its own: mutual TLS
        # refuses it (server-only TLS would let it in).
        anonymous = profile("client", connect=[f"tls/127.0.0.1:{PORT_A}"])
        anonymous["transport/link/tls/root_ca_certificate"] = str(good / "ca.pem")
        anonymous["connect/timeout_ms"] = 2000
        with pytest.raises(zenoh.ZError):
            zenoh.open(to_zenoh(anonymous))
        # ... and a plain TCP session cannot speak to a TLS endpoint either.
        plain = profile("client", connect=[f"tcp/127.0.0.1:{PORT_A}"])
        plain["connect/timeout_ms"] = 2000
        with pytest.raises(zenoh.ZError):
            zenoh.open(to_zenoh(plain))
    finally:
        a.close()


# ------------------------------------------------------ two hosts, two network stacks, TLS

@pytest.fixture
def tls_hosts() -> Iterator[tuple[str, str]]:
    """Namespaces (robot, base) joined by a veth pair: 192.0.2.21/24 <-> 192.0.2.22/24."""
    with veth_pair("tls-", ROBOT_IP, BASE_IP) as hosts:
        yield hosts


def test_two_hosts_run_the_graph_over_mutual_tls(
    tls_hosts: tuple[str, str], tmp_path: Path
) -> None:
    ns_robot, ns_base = tls_hosts
    path = copy_launch(tmp_path / "site")
    assert cli.main(["launch", str(path), "--make-certs", str(path.parent / "certs")]) == 0
    samples = 6
    scenario = short_scenario(tmp_path, samples)
    robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
    robot = launch_in(ns_robot, path, "robot", scenario, robot_log)
    procs = [robot]
    try:
        assert wait_until(lambda: "router listening" in robot_log.read_text()
                          or robot.poll() is not None, 30.0, step_s=0.1)
        base = launch_in(ns_base, path, "base", scenario, base_log)
        procs.append(base)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=75)
    finally:
        stop(procs)
    rlog, blog = robot_log.read_text(), base_log.read_text()
    assert robot.returncode == 0, rlog
    assert base.returncode == 0, blog
    assert (f"router listening on tls/{ROBOT_IP}:7447, {DEFAULT_TLS_LOCAL}, connecting to "
            f"tls/{BASE_IP}:7447 (mutual TLS)") in rlog, rlog
    assert f"{samples} samples published, 0 lockstep timeouts" in rlog, rlog
    # The base's reports and tracks crossed the TLS link to the robot's simulator ...
    for key in [*(f"perception/{m}/objects" for m in METHODS), "perception/fused/tracks"]:
        assert counts(rlog, "simulator", key) == (samples, 0, 0, 0), (key, rlog)
    # ... and the base got the robot's poses and features and tracked from them.
    assert counts(blog, "fusion", "perception/fused/tracks") == (0, samples, 0, 0), blog
    for m in METHODS:
        assert counts(blog, m, "map/pose") == (samples, 0, 0, 0), blog
    assert counts(blog, "mba", "features/objects") == (samples, 0, 0, 0), blog
    assert "did not receive everything" not in rlog, rlog


_PROBE = """
import json, sys, time, zenoh
from transport.config import profile, to_zenoh
s = zenoh.open(to_zenoh(profile("client", connect=[sys.argv[1]])))
seen, end = set(), time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    seen |= {str(r.ok.key_expr) for r in s.liveliness().get("dynobs/**", timeout=0.5)
             if r.ok is not None}
    time.sleep(0.2)
print(json.dumps(sorted(seen)))
s.close()
"""


def _alive_in(ns: str, seconds: float) -> set[str]:
    """Every liveliness token the router of `ns` knows of during `seconds`."""
    out = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", _PROBE,
                          DEFAULT_TLS_LOCAL, str(seconds)], cwd=REPO, capture_output=True,
                         text=True, timeout=seconds + 30, check=True)
    return {k.rpartition("/")[2] for k in json.loads(out.stdout.splitlines()[-1])}


def test_a_host_with_another_cas_certificate_never_links(
    tls_hosts: tuple[str, str], tmp_path: Path
) -> None:
    ns_robot, ns_base = tls_hosts
    site, rogue = copy_launch(tmp_path / "site"), copy_launch(tmp_path / "rogue")
    for path in (site, rogue):  # the same file and addresses, two different CAs
        assert cli.main(["launch", str(path), "--make-certs", str(path.parent / "certs")]) == 0
    scenario = short_scenario(tmp_path, 50)
    robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
    procs = [launch_in(ns_robot, site, "robot", scenario, robot_log),
             launch_in(ns_base, rogue, "base", scenario, base_log)]
    try:
        def up() -> bool:
            return all("router listening" in log.read_text() or p.poll() is not None
                       for p, log in zip(procs, (robot_log, base_log), strict=True))

        assert wait_until(up, 30.0, step_s=0.1), (robot_log.read_text(), base_log.read_text())
        time.sleep(1.0)  # two retry periods of the routers: a valid pair would link by now
        started = time.monotonic()
        robot_sees = _alive_in(ns_robot, 4.0)
        base_sees = _alive_in(ns_base, 1.0)
        assert time.monotonic() - started < 30
        assert all(p.poll() is None for p in procs)  # both still waiting for the other
    finally:
        stop(procs)
    assert "launch-robot" in robot_sees and "launch-base" not in robot_sees, robot_sees
    assert not {"sta", "mba", "fusion"} & robot_sees, robot_sees
    assert "launch-base" in base_sees and "launch-robot" not in base_sees, base_sees
    assert "simulator" not in base_sees
