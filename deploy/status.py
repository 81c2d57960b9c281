"""How a run's services are doing, as one line while it runs and as a table at the end.

Both read the replies of ``admin/*/status`` (:meth:`services.runtime.Node.status`): per key,
the messages received, published, rejected and dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from protocol import keys


def status_line(statuses: Mapping[str, Any], elapsed_s: float) -> str:
    parts = [f"[{elapsed_s:5.1f}s]"]
    for _key, st in sorted(statuses.items()):
        if "keys" not in st:
            continue
        pub = sum(c["published"] for c in st["keys"].values())
        rej = sum(c["rejected"] for c in st["keys"].values())
        parts.append(f"{st['service']} {pub}" + (f" (rej {rej})" if rej else ""))
    return " | ".join(parts)


def counts_table(statuses: Mapping[str, Any]) -> str:
    """Per service and key: received / published / rejected / dropped."""
    rows = [("service", "key", "received", "published", "rejected", "dropped")]
    notes = []
    for _, st in sorted(statuses.items(), key=lambda kv: str(kv[1].get("service", kv[0]))):
        if "keys" not in st:
            notes.append(f"{kv_name(st)}: {st.get('error', 'no status')}")
            continue
        prefix = keys.robot_prefix(st.get("robot", keys.DEFAULT_ROBOT)) + "/"
        for k, c in sorted(st["keys"].items()):
            rows.append((st["service"], k.removeprefix(prefix), str(c["received"]),
                         str(c["published"]), str(c["rejected"]), str(c["dropped"])))
        if st.get("lockstep_timeouts"):
            notes.append(f"{st['service']}: {st['lockstep_timeouts']} lockstep timeouts, "
                         f"missing {st.get('lockstep_missing')}")
        if st.get("last_error"):
            notes.append(f"{st['service']}: last error: {st['last_error']}")
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) if i < 2 else cell.rjust(w)
                       for i, (cell, w) in enumerate(zip(r, widths, strict=True)))
             for r in rows]
    return "\n".join(lines + notes)


def kv_name(st: Mapping[str, Any]) -> str:
    return str(st.get("service", "?"))
