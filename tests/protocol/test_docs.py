"""docs/protocol.md must list every field the codec puts on the wire."""

from __future__ import annotations

import typing
from pathlib import Path

import msgspec

import protocol as p

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()


def _nested_structs(cls: type) -> set[type]:
    found = {cls}
    for hint in typing.get_type_hints(cls).values():
        stack = [hint]
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, msgspec.Struct) and tp not in found:
                found |= _nested_structs(tp)
            stack.extend(typing.get_args(tp))
    return found


def test_every_field_is_documented() -> None:
    missing = []
    for msg_cls in p.MESSAGE_TYPES.values():
        assert f"## {msg_cls.TYPE}" in DOC, f"no section for {msg_cls.TYPE}"
        for cls in _nested_structs(msg_cls):
            for f in msgspec.structs.fields(cls):
                if f"`{f.name}`" not in DOC:
                    missing.append(f"{cls.__name__}.{f.name}")
    assert not missing, f"undocumented fields: {missing}"
