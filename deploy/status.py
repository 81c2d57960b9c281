"""How a run's services are doing, as one line while it runs and as a table at the end.

Both read the replies of ``admin/*/status`` (:meth:`services.runtime.Node.status`): per key,
the messages received, published, rejected and dropped; per service its overload (design
§10): inbox depth now and peak, messages dropped on purpose per reason, and input-to-output
latency p50/p99 over the last seconds.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from protocol import keys


def dropped_total(st: Mapping[str, Any]) -> int:
    """Messages a service dropped on purpose, all reasons (0 for an older status)."""
    return sum(int(n) for n in (st.get("dropped") or {}).values())


def latency_ms(st: Mapping[str, Any]) -> tuple[float, float] | None:
    """(p50, p99) of a service's input-to-output latency in ms, None without one."""
    lat = st.get("latency_ms")
    return (float(lat["p50"]), float(lat["p99"])) if lat else None


def overload_brief(st: Mapping[str, Any]) -> str:
    """The status line's overload of one service: `` q3 drop 45 210/820ms``, each part only
    when there is something to show (queue depth, drops, latency p50/p99)."""
    out = ""
    depth = int(st.get("inbox_depth") or 0)
    if depth:
        out += f" q{depth}"
    dropped = dropped_total(st)
    if dropped:
        out += f" drop {dropped}"
    lat = latency_ms(st)
    if lat is not None:
        out += f" {lat[0]:.0f}/{lat[1]:.0f}ms"
    return out


def overload_text(st: Mapping[str, Any]) -> str:
    """``dynobs status``'s overload line of one service (inbox, drops per reason, latency)."""
    inbox = st.get("inbox") or {}
    text = (f"inbox {st.get('inbox_depth', 0)} (peak {st.get('inbox_peak', 0)}, "
            f"{inbox.get('bytes', 0) / 1e6:.2f} MB, peak {inbox.get('peak_bytes', 0) / 1e6:.2f}"
            " MB)")
    by_reason = {k: v for k, v in (st.get("dropped") or {}).items() if v}
    text += "  dropped " + (" ".join(f"{k} {v}" for k, v in sorted(by_reason.items()))
                            if by_reason else "0")
    lat = st.get("latency_ms")
    if lat:
        text += (f"  latency p50 {lat['p50']:.0f} ms p99 {lat['p99']:.0f} ms "
                 f"(n {lat['n']}, last {lat['window_s']:g} s)")
    return text


def status_line(statuses: Mapping[str, Any], elapsed_s: float) -> str:
    """One line: per service, messages published, rejected, and its overload brief."""
    parts = [f"[{elapsed_s:5.1f}s]"]
    for _key, st in sorted(statuses.items()):
        if "keys" not in st:
            continue
        pub = sum(c["published"] for c in st["keys"].values())
        rej = sum(c["rejected"] for c in st["keys"].values())
        parts.append(f"{st['service']} {pub}" + (f" (rej {rej})" if rej else "")
                     + overload_brief(st))
    return " | ".join(parts)


def overload_table(statuses: Mapping[str, Any]) -> str:
    """Per service: inbox depth now and peak, dropped on purpose (per reason), latency."""
    rows = [("service", "inbox", "peak", "dropped", "p50 ms", "p99 ms")]
    for _, st in sorted(statuses.items(), key=lambda kv: str(kv[1].get("service", kv[0]))):
        if "keys" not in st:
            continue
        lat = latency_ms(st)
        by_reason = {k: v for k, v in (st.get("dropped") or {}).items() if v}
        dropped = str(dropped_total(st)) + (
            " (" + ", ".join(f"{k} {v}" for k, v in sorted(by_reason.items())) + ")"
            if by_reason else "")
        rows.append((str(st["service"]), str(st.get("inbox_depth", 0)),
                     str(st.get("inbox_peak", 0)), dropped,
                     "-" if lat is None else f"{lat[0]:.0f}",
                     "-" if lat is None else f"{lat[1]:.0f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(w) if i == 0 else cell.rjust(w)
                               for i, (cell, w) in enumerate(zip(r, widths, strict=True)))
                     for r in rows)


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
