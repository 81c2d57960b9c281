"""``dynobs launch --make-certs DIR``: the certificates of a launch file's ``[tls]`` table."""

from __future__ import annotations

import sys
from pathlib import Path

from deploy.graph import DEFAULT_GRAPH
from deploy.launch_file import LaunchError, endpoint_address, is_wildcard, load_launch
from deploy.tls import TlsError, make_certs, parse_hosts


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_make_certs(directory: Path, hosts_arg: str | None, launch_file: Path | None,
                   graph_path: Path = DEFAULT_GRAPH) -> int:
    """``--make-certs DIR``: a CA and each host's certificate; 0, or 2 naming what is wrong.

    Hosts and their addresses come from ``--hosts`` (``NAME=ADDRESS``, comma-separated) or
    from the launch file's hosts and their non-wildcard listen endpoints."""
    try:
        known: dict[str, list[str]] | None = None
        if launch_file is not None:
            launch = load_launch(launch_file, graph_path)
            known = {h.name: [endpoint_address(e) for e in h.listen if not is_wildcard(e)]
                     for h in launch.hosts}
        items = [i for i in (hosts_arg or "").split(",") if i.strip()]
        hosts = parse_hosts(items, known)
        written = make_certs(directory, hosts)
    except (LaunchError, TlsError) as exc:
        _say(f"dynobs launch --make-certs: {exc}")
        return 2
    for path in written:
        _say(f"wrote {path}")
    for name, addresses in hosts.items():
        _say(f"host {name}: {directory / name}.pem, {directory / name}.key "
             f"(subjectAltName {', '.join(addresses)})")
    _say(f"copy {directory}/ca.pem and a host's own .pem and .key to that host only; "
         f"keep {directory}/ca.key off the hosts (it signs new certificates)")
    return 0
