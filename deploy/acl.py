"""The access control of a secured router, generated from the service graph (docs/security.md).

Zenoh's ``access_control`` (default permission ``deny``) is enforced by the router, per
message, on the transport it arrives by (``ingress``) or leaves by (``egress``); a rule
applies when the message's key expression is *included* in one of the rule's (a wider
request, e.g. a subscription to ``dynobs/r1/**`` checked against ``dynobs/r1/sim/scan``,
does not match). Subjects are the Zenoh user names of :mod:`transport.auth`
(``ROBOT.NAME``), and for the links between launch hosts the host certificates' common
names. Every rule is confined to ``dynobs/{robot}/``, so a robot's identities never reach
another robot's keys.

What each identity may do (``P`` = ``dynobs/{robot}``), as :func:`grants` lists it:

- a **service** of the graph (one per classifier method): put on its graph ``outputs`` only;
  subscribe to (and be sent) its ``inputs`` only, and the service whose ``run_params`` take
  the run's ``await_keys`` (the simulator, in lockstep) also every other service's outputs
  and declare ``alive/{service}/done``; declare only ``alive/{service}``; serve only
  ``admin/{service}/*``; see who is alive (``alive/*``). A publisher is also told of every
  subscription under ``P`` (its Zenoh client sends a put only when it knows of a subscriber).
- **observer**: subscribe to everything under ``P``; query ``admin/*/status`` only; see who
  is alive; as ``dynobs record``/``viz`` or the scoring recorder, declare their tokens and
  serve their admin keys (:data:`TOOLS`).
- **operator**: everything the observer may, and query every ``admin/**`` key: swap, stop,
  config and fusion's rule.
- **router** of another launch host (certificate common name = host name): every message on
  ``P/**`` both ways (each router enforces the rules of its own clients).

So only the controller may put ``control/cmd_vel`` and only the simulator (the graph's
publisher of ``sim/**``) may put ``sim/scan``, ``sim/odom``, ``sim/truth``; a classifier
that puts ``control/cmd_vel`` is dropped at the router, and a token ``alive/kf`` declared by
anyone but kf's identity never leaves it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from deploy.graph import Graph, ServiceSpec, resolve_key
from deploy.secrets import Secrets
from protocol import keys
from transport.auth import Identity

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message type Zenoh's access control filters."""
TOOLS = ("recorder", "record", "viz")
"""Nodes outside the graph an observer or operator runs (deploy.recorder, deploy.record,
deploy.viz): their ``alive/`` and ``admin/`` names."""
AWAIT_SETTING = "await_keys"
"""The run setting (deploy.graph.RUN_SETTINGS) of a service that subscribes to every other
service's outputs (the simulator's lockstep)."""


@dataclass(frozen=True)
class Grant:
    """One allow rule: `messages` on `flows` for keys included in `key_exprs`."""

    messages: tuple[str, ...]
    flows: tuple[str, ...]
    key_exprs: tuple[str, ...]

    def rule(self, rule_id: str) -> dict[str, Any]:
        return {"id": rule_id, "permission": "allow", "messages": list(self.messages),
                "flows": list(self.flows), "key_exprs": list(self.key_exprs)}


def _grant(messages: str, flow: str, *key_exprs: str) -> Grant:
    return Grant(tuple(messages.split()), tuple(flow.split()), tuple(dict.fromkeys(key_exprs)))


def _see_alive(p: str) -> list[Grant]:
    return [_grant("liveliness_query declare_liveliness_subscriber", "ingress", f"{p}/alive/*"),
            _grant("liveliness_token", "egress", f"{p}/alive/*")]


def _serve(p: str, names: Sequence[str]) -> list[Grant]:
    """Declare ``alive/{name}``, serve ``admin/{name}/*``, and be sent admin queries."""
    return [_grant("liveliness_token", "ingress", *(f"{p}/alive/{n}" for n in names)),
            _grant("declare_queryable reply", "ingress", *(f"{p}/admin/{n}/*" for n in names)),
            _grant("query", "egress", f"{p}/admin/**")]


def service_grants(spec: ServiceSpec, graph: Graph, robot: str) -> list[Grant]:
    """What service `spec` of the expanded `graph` may do (see the module doc)."""
    p = keys.robot_prefix(robot)
    reads = [resolve_key(port.key, robot) for port in spec.inputs]
    source = any(setting == AWAIT_SETTING for _field, setting in spec.run_params)
    if source:
        reads += [resolve_key(port.key, robot) for s in graph.services if s is not spec
                  for port in s.outputs]
    out: list[Grant] = []
    if spec.outputs:
        out += [_grant("put", "ingress", *(resolve_key(o.key, robot) for o in spec.outputs)),
                _grant("declare_subscriber", "egress", f"{p}/**")]
    if reads:
        out += [_grant("declare_subscriber", "ingress", *reads),
                _grant("put", "egress", *reads)]
    out += _serve(p, [spec.name])
    if source:  # the source announces the run's end (deploy.launcher)
        out.append(_grant("liveliness_token", "ingress", keys.done(spec.name, robot)))
    return out + _see_alive(p)


def observer_grants(robot: str, operator: bool = False) -> list[Grant]:
    """An observer's rights; with `operator`, an operator's (the whole admin space)."""
    p = keys.robot_prefix(robot)
    asks = f"{p}/admin/**" if operator else f"{p}/admin/*/status"
    return [_grant("declare_subscriber", "ingress", f"{p}/**"),
            _grant("put", "egress", f"{p}/**"),
            _grant("query", "ingress", asks),
            _grant("reply", "egress", asks),
            _grant("declare_queryable", "egress", f"{p}/admin/**"),
            *_serve(p, TOOLS), *_see_alive(p)]


def router_grants(robot: str) -> list[Grant]:
    return [_grant(" ".join(ALL_MESSAGES), "ingress egress", f"{keys.robot_prefix(robot)}/**")]


def grants(identity: Identity, graph: Graph) -> list[Grant]:
    """What `identity` may do; `graph` expanded with its robot's classifier methods. A
    router identity gets nothing by name (routers are subjects by certificate)."""
    if identity.role == "service":
        return service_grants(graph.service(identity.name), graph, identity.robot)
    if identity.role in ("observer", "operator"):
        return observer_grants(identity.robot, operator=identity.role == "operator")
    return []


def robot_graph(graph: Graph, identities: Mapping[str, Identity]) -> Graph:
    """`graph` expanded with the methods that have a service identity (every service
    identity that is not one of the graph's fixed services is a classifier method)."""
    fixed = {s.name for s in graph.services if not s.per_method}
    methods = sorted(n for n, i in identities.items() if i.role == "service" and n not in fixed)
    return graph.expand(methods)


def access_control(secrets: Secrets, graph: Graph,
                   peer_routers: Mapping[str, Sequence[str]] | None = None) -> dict[str, Any]:
    """The ``access_control`` object of a router serving every robot of `secrets`.

    `graph` is the unexpanded service graph; `peer_routers` maps a robot to the certificate
    common names of the other launch hosts' routers (a launch with ``[tls]``)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def add(subject: dict[str, Any], granted: Sequence[Grant]) -> None:
        ids = [f"{subject['id']}/{k}" for k in range(len(granted))]
        rules.extend(g.rule(i) for g, i in zip(granted, ids, strict=True))
        subjects.append(subject)
        policies.append({"id": subject["id"], "rules": ids, "subjects": [subject["id"]]})

    for robot in secrets.robots():
        identities = secrets.of(robot)
        g = robot_graph(graph, identities)
        for ident in identities.values():
            granted = grants(ident, g)
            if granted:
                add({"id": ident.user, "usernames": [ident.user]}, granted)
        names = list((peer_routers or {}).get(robot, ()))
        if names:
            add({"id": f"{robot}.routers", "cert_common_names": names}, router_grants(robot))
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


PLACEHOLDER = "METHOD"
"""The method name :func:`permission_table` expands the per-method service with."""


def permission_table(graph: Graph, robot: str = keys.DEFAULT_ROBOT) -> list[str]:
    """What each identity may do, as the Markdown table of docs/security.md (keys relative
    to ``dynobs/{robot}/``; a classifier as ``{method}``)."""
    g = graph.expand([PLACEHOLDER])
    prefix = keys.robot_prefix(robot) + "/"

    def cell(granted: Sequence[Grant], message: str) -> str:
        found = [k.removeprefix(prefix).replace(PLACEHOLDER, "{method}") for gr in granted
                 if message in gr.messages and "ingress" in gr.flows for k in gr.key_exprs]
        return ", ".join(f"`{k}`" for k in found) or "—"

    rows: list[tuple[str, ...]] = [
        ("identity", "put", "subscribe", "declare token", "serve", "query"),
            ("---",) * 6]
    named: list[tuple[str, list[Grant]]] = [
        (s.name.replace(PLACEHOLDER, "{method}"), service_grants(s, g, robot))
        for s in g.services]
    named += [("observer", observer_grants(robot)),
              ("operator", observer_grants(robot, operator=True))]
    for name, granted in named:
        rows.append((f"`{name}`", *(cell(granted, m) for m in (
            "put", "declare_subscriber", "liveliness_token", "declare_queryable", "query"))))
    return ["| " + " | ".join(row) + " |" for row in rows]
