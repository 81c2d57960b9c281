"""Issue #17, on one secured router: identities, the graph's access control, isolated robots.

``dynobs secrets init`` writes the identities; the router is the one ``dynobs run --secure``
opens (:func:`deploy.secure.run_router`, in this process, loopback port 27610); every other
party is a real Zenoh client session authenticated as one identity, or a real classifier
node process. Each negative check has a positive control on the same keys that arrives
first, so "nothing arrived" means the router dropped it, not that it was slow.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh

from deploy import cli
from deploy.acl import access_control, grants, permission_table, robot_graph
from deploy.graph import load_graph, resolve_key
from deploy.run_plan import RunOptions
from deploy.secrets import load_secrets
from deploy.secure import run_router
from protocol import VelocityCommand, encode, keys
from tests.transport.helpers import REPO, endpoint, output, process, wait_until
from transport.auth import PASSWORDS, SecretsError, load_identity
from transport.config import profile, to_zenoh
from transport.session import (
    CredentialsRefused,
    alive_services,
    client_session,
    open_session,
    query_json,
)

PORT = 27610
METHODS = "kf,mba"
"""The classifier identities of this file's directory: no sta, so a swap to sta is refused."""


@dataclass
class Site:
    secrets: Path
    endpoint: str
    router: Any


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    """A secrets directory for robots r1 and r2 and the secured router of a run over it."""
    secrets = tmp_path_factory.mktemp("secure") / "secrets"
    for robot in ("r1", "r2"):
        assert cli.main(["secrets", "init", str(secrets), "--robot", robot,
                         "--methods", METHODS]) == 0
    opts = RunOptions(listen=endpoint(PORT), secure=secrets)
    graph = load_graph().expand(METHODS.split(","))
    router = open_session(run_router(opts, graph))
    try:
        yield Site(secrets, endpoint(PORT), router)
    finally:
        router.close()


def session_of(site: Site, name: str, robot: str = "r1") -> Any:
    return client_session(site.endpoint, identity=load_identity(site.secrets, robot, name))


def command(seq: int, reason: str) -> bytes:
    return encode(VelocityCommand(robot="r1", seq=seq, stamp=time.time(), speed=1.0,
                                  omega_rad=0.0, reason=reason))


class Inbox:
    """Every (key, payload) a subscription receives."""

    def __init__(self, session: Any, keyexpr: str) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(keyexpr, self._on)

    def _on(self, sample: Any) -> None:
        with self.lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def reasons(self) -> list[str]:
        with self.lock:
            return [msgspec.msgpack.decode(p)["reason"] for _k, p in self.got]

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, _p in self.got}


def code_of(argv: list[str]) -> int:
    """``dynobs ARGV``'s exit status, in this process (argparse and --secure exit 2)."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def put_until(session: Any, key: str, payload: bytes, arrived: Any, timeout_s: float = 10.0
              ) -> bool:
    """Put `payload` on `key` every 50 ms until `arrived()` (a positive control)."""
    pub = session.declare_publisher(key)
    try:
        return bool(wait_until(lambda: pub.put(payload) or arrived(), timeout_s, step_s=0.05))
    finally:
        pub.undeclare()


# ------------------------------------------------------------------------------ identities

def test_secrets_init_writes_private_identities_and_keeps_them(tmp_path: Path) -> None:
    secrets = tmp_path / "s"
    assert cli.main(["secrets", "init", str(secrets), "--methods", "kf"]) == 0
    names = {p.stem for p in (secrets / "r1").glob("*.json")}
    graph = {s.name for s in load_graph().services if not s.per_method}
    assert names == graph | {"kf", "operator", "observer"}
    for path in [secrets / PASSWORDS, *(secrets / "r1").glob("*.json")]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    for path in (secrets, secrets / "r1"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o700, path
    kf = json.loads((secrets / "r1/kf.json").read_text())
    assert kf["user"] == "r1.kf" and kf["role"] == "service" and len(kf["password"]) >= 32
    # Again, with an operator more and another robot: nothing existing changes.
    assert cli.main(["secrets", "init", str(secrets), "--methods", "kf",
                     "--operator", "operator", "--operator", "alice"]) == 0
    assert cli.main(["secrets", "init", str(secrets), "--robot", "r2", "--methods", "kf"]) == 0
    assert json.loads((secrets / "r1/kf.json").read_text()) == kf
    assert json.loads((secrets / "r1/alice.json").read_text())["role"] == "operator"
    loaded = load_secrets(secrets)
    assert loaded.robots() == ["r1", "r2"]
    lines = (secrets / PASSWORDS).read_text().splitlines()
    assert f"r1.kf:{kf['password']}" in lines
    assert len(lines) == sum(len(loaded.of(r)) for r in loaded.robots())


def test_bad_secrets_are_one_line_and_exit_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["secrets", "init", str(tmp_path / "s"), "--robot", "r 1"]) == 2
    assert "robot id 'r 1'" in capsys.readouterr().err
    missing = tmp_path / "nowhere"
    for argv in (["status", "r1", "--secure", str(missing)],
                 ["swap", "r1", "kf", "--to", "mba", "--secure", str(missing)]):
        assert code_of(argv) == 2
        err = capsys.readouterr().err
        assert "no such secrets directory or identity file" in err and "Traceback" not in err
    (tmp_path / "s2").mkdir()
    for argv in (["run", "--secure", str(missing), "--listen", endpoint(PORT + 9)],
                 ["run", "--secure", str(tmp_path / "s2"), "--listen", endpoint(PORT + 9)]):
        run = subprocess.run([sys.executable, "-m", "deploy", *argv], cwd=REPO, text=True,
                             capture_output=True, timeout=120)
        assert run.returncode == 2, run.stderr
        assert "dynobs secrets init" in run.stderr and "Traceback" not in run.stderr
    # A key readable by others is refused, naming the fix.
    assert cli.main(["secrets", "init", str(tmp_path / "s3"), "--methods", "kf"]) == 0
    (tmp_path / "s3/r1/kf.json").chmod(0o644)
    with pytest.raises(SecretsError, match="chmod 600"):
        load_identity(tmp_path / "s3", "r1", "kf")


# ------------------------------------------------------------------------ the generated ACL

def test_the_acl_is_default_deny_and_follows_the_graph(site: Site) -> None:
    secrets = load_secrets(site.secrets)
    acl = access_control(secrets, load_graph())
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())

    def who_may(message: str, key: str, flow: str = "ingress") -> set[str]:
        return {p["subjects"][0] for p in acl["policies"] for rid in p["rules"]
                if message in rules[rid]["messages"] and flow in rules[rid]["flows"]
                and any(_includes(k, key) for k in rules[rid]["key_exprs"])}

    for robot in ("r1", "r2"):
        assert who_may("put", keys.cmd_vel(robot)) == {f"{robot}.controller"}
        for key in (keys.scan(robot), keys.odom(robot), keys.truth(robot)):
            assert who_may("put", key) == {f"{robot}.simulator"}, key
        assert who_may("liveliness_token", keys.alive("kf", robot)) == {f"{robot}.kf"}
        assert who_may("put", keys.perception("kf", robot)) == {f"{robot}.kf"}
        assert who_may("query", keys.admin("kf", "stop", robot)) == {f"{robot}.operator"}
        assert who_may("query", keys.admin("fusion", "rule", robot)) == {f"{robot}.operator"}
        assert who_may("query", keys.admin("kf", "config", robot)) == {f"{robot}.operator"}
        assert who_may("query", keys.admin("kf", "status", robot)) == {
            f"{robot}.operator", f"{robot}.observer"}
    # Every rule stays inside one robot's keys.
    for rule in rules.values():
        robot = rule["id"].split(".")[0]
        assert all(k.startswith(f"dynobs/{robot}/") for k in rule["key_exprs"]), rule
    # A service subscribes to its graph inputs only (the simulator: also what it awaits).
    g = robot_graph(load_graph(), secrets.of("r1"))
    features = grants(secrets.of("r1")["features"], g)
    subscribed = {k for gr in features if "declare_subscriber" in gr.messages
                  and "ingress" in gr.flows for k in gr.key_exprs}
    assert subscribed == {resolve_key(p.key, "r1") for p in g.service("features").inputs}


def test_docs_security_lists_what_each_identity_may_do() -> None:
    doc = (REPO / "docs/security.md").read_text().splitlines()
    table = permission_table(load_graph())
    start = doc.index(table[0])
    assert doc[start:start + len(table)] == table


def _includes(rule_key: str, key: str) -> bool:
    """Whether `rule_key` (``*`` one chunk, ``**`` any number) includes concrete `key`."""

    def match(r: list[str], k: list[str]) -> bool:
        if not r:
            return not k
        if r[0] == "**":
            return any(match(r[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and r[0] in ("*", k[0]) and match(r[1:], k[1:])

    return match(rule_key.split("/"), key.split("/"))


# ------------------------------------------------------------------- sessions on the router

def test_a_session_without_credentials_or_with_a_wrong_password_is_refused(
    site: Site, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(to_zenoh(profile("client", connect=[site.endpoint])))
    assert cli.main(["status", "r1", "--connect", site.endpoint]) == 1
    assert "refused the session" in capsys.readouterr().err
    forged = tmp_path / "operator.json"
    body = json.loads((site.secrets / "r1/operator.json").read_text())
    forged.write_text(json.dumps({**body, "password": "guessed"}))
    forged.chmod(0o600)
    with pytest.raises(CredentialsRefused):
        client_session(site.endpoint, identity=load_identity(forged, "r1", None))
    assert code_of(["status", "r1", "--connect", site.endpoint, "--secure", str(forged)]) == 2
    err = capsys.readouterr().err
    assert "refused identity r1.operator" in err and "Traceback" not in err
    # The real operator gets in.
    assert cli.main(["status", "r1", "--connect", site.endpoint,
                     "--secure", str(site.secrets)]) == 1  # in, but no service is running
    assert "no live services for robot r1" in capsys.readouterr().out


def test_a_classifier_putting_cmd_vel_is_dropped(site: Site) -> None:
    sta_like, robot_base = session_of(site, "mba"), session_of(site, "simulator")
    controller = session_of(site, "controller")
    try:
        inbox = Inbox(robot_base, keys.cmd_vel())  # the simulator drives the robot by it
        for seq in range(20):
            sta_like.put(keys.cmd_vel(), command(seq, "injected by mba"))
        pub = sta_like.declare_publisher(keys.cmd_vel())
        for seq in range(20):
            pub.put(command(seq, "injected by mba"))
        # The controller's own command arrives (the positive control) ...
        assert put_until(controller, keys.cmd_vel(), command(0, "controller"),
                         lambda: "controller" in inbox.reasons())
        # ... and none of the classifier's ever did.
        assert "injected by mba" not in inbox.reasons()
    finally:
        for s in (sta_like, robot_base, controller):
            s.close()


def test_a_faked_liveliness_token_is_not_accepted(site: Site) -> None:
    faker, kf = session_of(site, "mba"), session_of(site, "kf")
    fusion, operator = session_of(site, "fusion"), session_of(site, "operator")
    try:
        seen: list[str] = []
        watcher = fusion.liveliness().declare_subscriber(
            keys.alive("*"), lambda s: seen.append(str(s.key_expr)), history=True)
        fake = faker.liveliness().declare_token(keys.alive("kf"))
        fake_fusion = faker.liveliness().declare_token(keys.alive("fusion"))
        mine = faker.liveliness().declare_token(keys.alive("mba"))
        assert wait_until(lambda: keys.alive("mba") in seen, 10.0), seen
        assert wait_until(lambda: "mba" in alive_services(operator), 10.0)
        assert keys.alive("kf") not in seen and keys.alive("fusion") not in seen
        assert alive_services(operator) == {"mba"}
        assert alive_services(site.router) == {"mba"}  # not even the router has it
        # kf's own identity may declare it.
        real = kf.liveliness().declare_token(keys.alive("kf"))
        assert wait_until(lambda: keys.alive("kf") in seen, 10.0), seen
        assert alive_services(operator) == {"kf", "mba"}
        for handle in (real, mine, fake_fusion, fake, watcher):
            handle.undeclare()
    finally:
        for s in (faker, kf, fusion, operator):
            s.close()


def test_r2s_identities_neither_receive_nor_affect_r1s_keys(site: Site) -> None:
    r1_sim, r1_odo = session_of(site, "simulator"), session_of(site, "odometry")
    r1_operator, r1_mba = session_of(site, "operator"), session_of(site, "mba")
    r2 = {n: session_of(site, n, "r2") for n in
          ("observer", "operator", "controller", "kf", "simulator", "odometry")}
    try:
        r1_data = Inbox(r1_odo, keys.scan("r1"))
        r1_cmds = Inbox(r1_sim, keys.cmd_vel("r1"))
        stolen = [Inbox(r2["observer"], expr) for expr in
                  ("dynobs/r1/**", "dynobs/**", keys.scan("r1"), keys.cmd_vel("r1"))]
        stolen.append(Inbox(r2["odometry"], keys.scan("r1")))
        # r1's scan reaches r1's odometry (the positive control), and no r2 identity.
        assert put_until(r1_sim, keys.scan("r1"), b"r1 scan", lambda: r1_data.got)
        # r2's controller cannot drive r1; r1's own controller can.
        for seq in range(10):
            r2["controller"].put(keys.cmd_vel("r1"), command(seq, "r2 controller"))
        r1_controller = session_of(site, "controller")
        assert put_until(r1_controller, keys.cmd_vel("r1"), command(0, "r1 controller"),
                         lambda: "r1 controller" in r1_cmds.reasons())
        r1_controller.close()
        assert "r2 controller" not in r1_cmds.reasons()
        assert all(not inbox.got for inbox in stolen), [i.keys() for i in stolen]
        # r2's kf cannot pose as r1's, r2's operator cannot read or stop r1's services.
        fake = r2["kf"].liveliness().declare_token(keys.alive("kf", "r1"))
        status = r1_mba.declare_queryable(keys.admin("mba", "status", "r1"),
                                          lambda q: q.reply(q.key_expr, b'{"service": "mba"}'))
        stops: list[str] = []
        stop = r1_mba.declare_queryable(
            keys.admin("mba", "stop", "r1"),
            lambda q: (stops.append(str(q.key_expr)), q.reply(q.key_expr, b"{}")))
        assert wait_until(lambda: query_json(r1_operator, keys.admin("mba", "status", "r1")),
                          10.0)
        assert query_json(r2["operator"], keys.admin("*", "status", "r1")) == {}
        assert query_json(r2["operator"], keys.admin("mba", "stop", "r1")) == {}
        assert stops == [] and "kf" not in alive_services(r1_operator)
        assert alive_services(r2["operator"], "r1") == set()
        # r2's own keys work for r2.
        r2_data = Inbox(r2["odometry"], keys.scan("r2"))
        assert put_until(r2["simulator"], keys.scan("r2"), b"r2 scan", lambda: r2_data.got)
        assert not r1_data.keys() & {keys.scan("r2")}
        for handle in (stop, status, fake):
            handle.undeclare()
    finally:
        for s in (r1_sim, r1_odo, r1_operator, r1_mba, *r2.values()):
            s.close()


# ------------------------------------------------------------- swap and stop on a real node

def _cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "deploy", *argv], cwd=REPO, text=True,
                          capture_output=True, timeout=120)


def test_swap_and_stop_by_an_observer_are_refused_and_an_operators_succeed(site: Site) -> None:
    operator = session_of(site, "operator")
    try:
        with process(["-m", "services.classifiers.node", "--method", "kf", "--connect",
                      site.endpoint, "--secure", str(site.secrets)]) as node:
            assert wait_until(lambda: "kf" in alive_services(operator), 60.0), output(node, 1)
            common = ("--connect", site.endpoint, "--secure", str(site.secrets))
            observer = (*common, "--identity", "observer")
            for argv in (("swap", "r1", "kf", "--to", "mba", "--timeout-s", "3", *observer),
                         ("stop", "r1", "kf", "--timeout-s", "3", *observer)):
                refused = _cli(*argv)
                assert refused.returncode == 1, refused
                assert "only an operator identity may swap or stop" in refused.stderr
            # The observer may read status, and kf runs untouched.
            status = _cli("status", "r1", "--json", *observer)
            assert status.returncode == 0, status.stderr
            doc = json.loads(status.stdout)
            assert doc["alive"] == ["kf"] and doc["status"]["kf"]["swaps"] == 0
            # A method without an identity in the directory cannot be swapped to.
            no_id = _cli("swap", "r1", "kf", "--to", "sta", *common)
            assert no_id.returncode == 1 and "no identity 'sta'" in no_id.stderr, no_id
            # The operator swaps: the process authenticates as mba from now on.
            swap = _cli("swap", "r1", "kf", "--to", "mba", *common)
            assert swap.returncode == 0, swap.stderr
            assert "r1: kf -> mba" in swap.stdout
            assert wait_until(lambda: alive_services(site.router) == {"mba"}, 10.0)
            stop = _cli("stop", "r1", "mba", *common)
            assert stop.returncode == 0, stop.stderr
            assert node.wait(timeout=30) == 0
    finally:
        operator.close()
