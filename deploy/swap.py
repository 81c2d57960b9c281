"""``dynobs swap`` and ``dynobs stop``: runtime control of a running pipeline (design §8).

``dynobs swap ROBOT METHOD --to OTHER [--weights FILE]`` asks the classifier node that runs
METHOD now (``admin/{METHOD}/swap``) to run OTHER from its next sample on, optionally with
OTHER's ``load_weights(FILE)``; ``--weights FILE`` alone reloads METHOD with that file. The
node replies once the new classifier runs, or with the reason it refused (the old one then
keeps running). After ``--to OTHER`` the process is service OTHER: ``alive/OTHER``,
``admin/OTHER/**``, ``perception/OTHER/objects``.

``dynobs stop ROBOT SERVICE`` asks SERVICE to exit cleanly (``admin/{SERVICE}/stop``) and
waits until its liveliness token is gone.

Exit status: 0 on success, 1 when no service answered or any refused (the reason is
printed on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from deploy.secure import add_secure_arguments, operator_session
from protocol import keys
from transport.config import DEFAULT_ROUTER_ENDPOINT

SWAP_TIMEOUT_S = 15.0
"""Building a classifier may import torch and read weights on a busy host."""


def ask(session: Any, selector: str, body: dict[str, Any] | None,
        timeout_s: float) -> dict[str, dict[str, Any]]:
    """Every reply to `selector` (sent with `body` as JSON), by replying key; error replies
    (and replies that are not JSON objects) as ``{"error": text}``."""
    payload = json.dumps(body) if body is not None else None
    out: dict[str, dict[str, Any]] = {}
    for n, reply in enumerate(session.get(selector, payload=payload, timeout=timeout_s)):
        ok = reply.ok
        if ok is not None:
            try:
                value = json.loads(ok.payload.to_bytes())
            except ValueError as exc:
                value = {"error": f"reply is not JSON: {exc}"}
            if not isinstance(value, dict):
                value = {"error": f"reply is not a JSON object: {value!r}"}
            out[str(ok.key_expr)] = value
        else:
            err = reply.err
            out[f"<error {n}>"] = {"error": err.payload.to_string() if err else "unknown"}
    return out


def request_swap(session: Any, robot: str, method: str, to: str | None,
                 weights: Path | None, timeout_s: float = SWAP_TIMEOUT_S
                 ) -> dict[str, dict[str, Any]]:
    """Ask the node running `method` to swap; its replies (see :func:`ask`).

    A relative `weights` path is made absolute here: it is read by the node's process, whose
    working directory is not the caller's (on another host a path must name the node's file).
    """
    body: dict[str, Any] = {}
    if to is not None:
        body["to"] = to
    if weights is not None:
        body["weights"] = str(Path(weights).expanduser().absolute())
    if not body:
        raise ValueError("swap: give --to METHOD and/or --weights FILE")
    return ask(session, keys.admin(method, "swap", robot), body, timeout_s)


def request_stop(session: Any, robot: str, service: str, timeout_s: float = 5.0
                 ) -> dict[str, dict[str, Any]]:
    return ask(session, keys.admin(service, "stop", robot), None, timeout_s)


def token_gone(session: Any, robot: str, service: str, timeout_s: float) -> bool:
    """Wait up to `timeout_s` for ``alive/{service}`` to disappear; True if it did."""
    deadline = time.monotonic() + timeout_s
    while True:
        present = any(r.ok is not None for r in session.liveliness().get(
            keys.alive(service, robot), timeout=1.0))
        if not present:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


def _no_reply(what: str, robot: str, service: str, connect: str, secure: bool = False) -> int:
    # Under --secure the router drops a control query of an identity that may not send it.
    hint = ("; under --secure only an operator identity may swap or stop, the router drops "
            "the query of any other") if secure else ""
    print(f"dynobs {what}: no service {service!r} of robot {robot} answers at {connect} "
          f"(is it running? see dynobs status {robot}{hint})", file=sys.stderr)
    return 1


def run_swap(args: argparse.Namespace) -> int:
    if args.to is None and args.weights is None:
        print("dynobs swap: give --to METHOD and/or --weights FILE", file=sys.stderr)
        return 2
    session = operator_session(args, args.robot, "swap")
    try:
        replies = request_swap(session, args.robot, args.method, args.to, args.weights,
                               args.timeout_s)
    finally:
        session.close()
    if not replies:
        return _no_reply("swap", args.robot, args.method, args.connect, args.secure is not None)
    failed = False
    for reply in replies.values():
        if reply.get("ok"):
            extra = f" with weights {reply['weights']}" if reply.get("weights") else ""
            start = reply.get("next_seq")
            print(f"{args.robot}: {reply.get('previous')} -> {reply.get('method')}{extra} "
                  f"(pid {reply.get('pid')}, from seq {start if start is not None else 'next'})")
        else:
            failed = True
            print(f"dynobs swap: {args.method} refused, still running it: "
                  f"{reply.get('error', reply)}", file=sys.stderr)
    return 1 if failed else 0


def run_stop(args: argparse.Namespace) -> int:
    session = operator_session(args, args.robot, "stop")
    try:
        replies = request_stop(session, args.robot, args.service, args.timeout_s)
        if not replies:
            return _no_reply("stop", args.robot, args.service, args.connect,
                             args.secure is not None)
        errors = [r["error"] for r in replies.values() if "error" in r]
        for error in errors:
            print(f"dynobs stop: {args.service}: {error}", file=sys.stderr)
        if errors:
            return 1
        pids = ", ".join(str(r.get("pid")) for r in replies.values())
        if not token_gone(session, args.robot, args.service, args.timeout_s):
            print(f"dynobs stop: {args.service} (pid {pids}) acknowledged but is still alive "
                  f"after {args.timeout_s} s", file=sys.stderr)
            return 1
    finally:
        session.close()
    print(f"{args.robot}: stopped {args.service} (pid {pids})")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("swap", help="swap a running classifier for another, or reload "
                              "its weights", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("robot", help="robot id, e.g. r1")
    p.add_argument("method", help="the method the node runs now")
    p.add_argument("--to", default=None, metavar="METHOD", help="registered classifier to run")
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="call load_weights(FILE) on the (new) classifier")
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--timeout-s", type=float, default=SWAP_TIMEOUT_S)
    add_secure_arguments(p)
    p.set_defaults(func=run_swap)

    p = subparsers.add_parser("stop", help="ask a running service to exit cleanly",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("robot", help="robot id, e.g. r1")
    p.add_argument("service", help="service name (a classifier's current method)")
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--timeout-s", type=float, default=5.0)
    add_secure_arguments(p)
    p.set_defaults(func=run_stop)
