"""One configuration path (issue #14): ``--set FIELD=VALUE`` typed from a config dataclass.

Every node takes repeatable ``--set FIELD=VALUE`` (:func:`add_set_argument`). ``FIELD`` names
a field of the node's core config dataclass (``FeatureConfig``, ``MbaConfig`` ...); a field
of a nested config is addressed with dots (``pemd.crossing_px=2`` for MBA, whose
``MbaConfig.pemd`` is a ``PemdConfig``); ``node.FIELD`` addresses the node's own settings
(``FusionNodeConfig``, ``ControllerNodeConfig``, ``SimulatorNodeConfig``: timing, pacing,
what the adapter waits for), so one name space covers both. A key of a mapping field is
addressed like a nested field (``weights.sta=2`` sets one entry of ``FusionConfig.weights``).

Values are parsed by the field's annotation:

- ``bool``: ``true false 1 0 yes no on off`` (any case);
- ``int``, ``float`` (``inf``, ``-inf`` and ``1e-3`` too), ``str``, ``Path``;
- ``Literal[...]``: one of the listed values;
- ``X | None``: ``none`` (or ``null``) for None, else an X;
- tuples, lists, sets: comma-separated (``a,b``) or a JSON array (``[1.0, 2.0]``); an empty
  value is the empty sequence; a fixed-length tuple must have its length;
- mappings: a JSON object (``{"sta": 2.0}``), replacing the whole mapping.

Overrides are applied with :func:`dataclasses.replace`, every changed level once with all of
its changes (so ``__post_init__`` checks run, and two fields that must agree can be changed
together); the last assignment of a field wins. An unknown field, a bad value or a value the
config's own checks refuse raises :class:`ParamError` (a ValueError) naming the field, the
expected type and the fields there are; a node turns it into ``parser.error`` (exit status 2,
no traceback).

The launcher goes the other way (:func:`to_set_args`): a ``[params.SERVICE]`` table of a graph
or launch file (field -> value, nested tables for nested fields) becomes ``--set`` argv items
that parse back to the same values.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import operator
import sys
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

C = TypeVar("C")
N = TypeVar("N")

NODE = "node"
"""The prefix of the node-level settings: ``--set node.deadline_s=0.2``."""

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}
_NONE = {"none", "null"}


class ParamError(ValueError):
    """A ``--set`` that cannot be applied: names the field, the expected type, the fields."""


# ---------------------------------------------------------------------------- types


def _hints(cls: type) -> dict[str, Any]:
    """The resolved annotation of every init field of dataclass `cls` (Any if unresolvable)."""
    try:
        resolved = typing.get_type_hints(cls)
    except Exception:
        resolved = {}
    module = sys.modules.get(cls.__module__)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = resolved.get(f.name, f.type)
        if isinstance(tp, str):
            try:
                tp = eval(tp, vars(module) if module else {})  # noqa: S307 - an annotation
            except Exception:
                tp = Any
        out[f.name] = tp
    return out


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    """(the type without None, whether None is allowed)."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) < len(typing.get_args(tp)):
            return (args[0] if len(args) == 1 else functools.reduce(operator.or_, args)), True
    return tp, False


def _dataclass_type(tp: Any) -> type | None:
    tp, _ = _strip_optional(tp)
    return tp if isinstance(tp, type) and dataclasses.is_dataclass(tp) else None


def _is_mapping(tp: Any) -> bool:
    tp, _ = _strip_optional(tp)
    origin = typing.get_origin(tp) or tp
    return isinstance(origin, type) and issubclass(origin, Mapping)


def _sequence_kind(tp: Any) -> tuple[type, tuple[Any, ...]] | None:
    """(container type, element types; ``(X, ...)`` for a variadic tuple) of a sequence."""
    origin = typing.get_origin(tp) or tp
    if not isinstance(origin, type) or origin in (str, bytes):
        return None
    if issubclass(origin, tuple):
        return tuple, typing.get_args(tp) or (Any, ...)
    if issubclass(origin, list | Sequence):
        return (list if origin is list else tuple), (*(typing.get_args(tp) or (Any,)), ...)
    if issubclass(origin, set | frozenset):
        return (frozenset if origin is not set else set), (*(typing.get_args(tp) or (Any,)), ...)
    return None


def describe(tp: Any) -> str:
    """The expected type of a value, as an error message says it."""
    tp, optional = _strip_optional(tp)
    suffix = " or none" if optional else ""
    if tp is bool:
        return "bool (true/false)" + suffix
    if tp in (int, float, str):
        return tp.__name__ + suffix
    if tp is Path:
        return "path" + suffix
    if typing.get_origin(tp) is typing.Literal:
        return "one of " + "|".join(str(a) for a in typing.get_args(tp)) + suffix
    if _dataclass_type(tp) is not None:
        return f"{tp.__name__} (set its fields with dots)" + suffix
    if _is_mapping(tp):
        args = typing.get_args(tp)
        inner = f" of {describe(args[0])} -> {describe(args[1])}" if len(args) == 2 else ""
        return "JSON object" + inner + suffix
    kind = _sequence_kind(tp)
    if kind is not None:
        _, elems = kind
        if len(elems) == 2 and elems[1] is Ellipsis:
            what = f"list of {describe(elems[0])}"
        else:
            what = f"{len(elems)} values ({', '.join(describe(e) for e in elems)})"
        return what + " (comma-separated or a JSON array)" + suffix
    if tp is Any:
        return "any (JSON or text)" + suffix
    return getattr(tp, "__name__", str(tp)) + suffix


def fields_of(cls: type, prefix: str = "") -> dict[str, Any]:
    """Every settable dotted field of dataclass `cls` (nested configs expanded) -> its type."""
    out: dict[str, Any] = {}
    for name, tp in _hints(cls).items():
        sub = _dataclass_type(tp)
        if sub is not None:
            out.update(fields_of(sub, f"{prefix}{name}."))
        else:
            out[prefix + name] = tp
    return out


# ---------------------------------------------------------------------------- values


def _fail(field: str, tp: Any, value: Any, why: str = "") -> ParamError:
    return ParamError(f"{field}: expected {describe(tp)}, got {value!r}" + (f" ({why})" if why
                                                                            else ""))


def coerce(value: Any, tp: Any, field: str = "value") -> Any:
    """`value` (the text of a ``--set``, or a TOML/JSON value) as type `tp`; ParamError names
    `field` and the expected type when it is not one."""
    base, optional = _strip_optional(tp)
    if isinstance(value, str) and optional and value.strip().lower() in _NONE:
        return None
    if value is None:
        if optional or base is Any:
            return None
        raise _fail(field, tp, value)
    if base is Any:
        if isinstance(value, str):
            try:
                return json.loads(value)
            except ValueError:
                return value
        return value
    if base is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise _fail(field, tp, value)
    if base is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise _fail(field, tp, value)
    if base is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value.strip())
            except ValueError:
                pass
        raise _fail(field, tp, value)
    if base is str:
        if isinstance(value, str):
            return value
        raise _fail(field, tp, value)
    if base is Path:
        if isinstance(value, str | Path) and str(value):
            return Path(value)
        raise _fail(field, tp, value)
    if typing.get_origin(base) is typing.Literal:
        allowed = typing.get_args(base)
        for a in allowed:
            try:
                candidate = coerce(value, type(a), field)
            except ParamError:
                continue
            if candidate == a:
                return a
        raise _fail(field, tp, value)
    if _dataclass_type(base) is not None:
        raise ParamError(f"{field}: a {base.__name__} has fields of its own; set them one by "
                         f"one: {', '.join(f'{field}.{k}' for k in fields_of(base))}")
    if _is_mapping(base):
        if isinstance(value, str):
            try:
                value = json.loads(value)
            except ValueError as exc:
                raise _fail(field, tp, value, f"not JSON: {exc}") from exc
        if not isinstance(value, Mapping):
            raise _fail(field, tp, value)
        args = typing.get_args(base)
        kt, vt = args if len(args) == 2 else (Any, Any)
        return {coerce(k, kt, f"{field} key"): coerce(v, vt, f"{field}.{k}")
                for k, v in value.items()}
    kind = _sequence_kind(base)
    if kind is not None:
        container, elems = kind
        items: list[Any]
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                try:
                    parsed = json.loads(text)
                except ValueError as exc:
                    raise _fail(field, tp, value, f"not JSON: {exc}") from exc
                if not isinstance(parsed, list):
                    raise _fail(field, tp, value)
                items = parsed
            else:
                items = [part.strip() for part in text.split(",")] if text else []
        elif isinstance(value, list | tuple | set | frozenset):
            items = list(value)
        else:
            raise _fail(field, tp, value)
        variadic = len(elems) == 2 and elems[1] is Ellipsis
        if not variadic and len(items) != len(elems):
            raise _fail(field, tp, value, f"{len(items)} values")
        types_ = [elems[0]] * len(items) if variadic else list(elems)
        out = [coerce(v, t, f"{field}[{i}]") for i, (v, t) in enumerate(zip(items, types_,
                                                                           strict=True))]
        return container(out)
    if isinstance(base, type) and isinstance(value, base):
        return value
    raise _fail(field, tp, value, "no --set parser for this type")


def format_value(value: Any) -> str:
    """The ``--set`` text of a TOML/JSON value that :func:`coerce` parses back to it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, int | str):
        return str(value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple | set | frozenset | Mapping):
        return json.dumps(_plain(value))
    return str(value)


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


# ---------------------------------------------------------------------------- assignments


def split_assignment(item: str) -> tuple[str, str]:
    """``"a.b=v"`` -> ``("a.b", "v")``; ParamError unless it has a field name and ``=``."""
    name, sep, value = item.partition("=")
    name = name.strip()
    if not sep or not name or any(not part for part in name.split(".")):
        raise ParamError(f"--set {item!r}: expected FIELD=VALUE (nested fields with dots)")
    return name, value


def _assignments(assignments: Iterable[str] | Mapping[str, Any]) -> list[tuple[str, Any]]:
    if isinstance(assignments, Mapping):
        return [(str(k), v) for k, v in flatten(assignments).items()]
    return [split_assignment(item) for item in assignments]


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables as dotted fields: ``{"pemd": {"n_th_max": 5}}`` -> ``{"pemd.n_th_max": 5}``."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _known(cls: type, prefix: str) -> str:
    listed = ", ".join(f"{k} ({describe(t)})" for k, t in fields_of(cls, prefix).items())
    return listed or "none"


def _apply(config: C, pending: list[tuple[list[str], Any]], prefix: str) -> C:
    """`config` with every (path, value) of `pending` applied, one replace() per level."""
    cls = type(config)
    hints = _hints(cls)
    changes: dict[str, Any] = {}
    nested: dict[str, list[tuple[list[str], Any]]] = {}
    for parts, raw in pending:
        name, rest = parts[0], parts[1:]
        field = prefix + ".".join(parts)
        if name not in hints:
            raise ParamError(f"{field}: {cls.__name__} has no field {prefix + name!r}; "
                             f"fields: {_known(cls, prefix)}")
        tp = hints[name]
        if _dataclass_type(tp) is not None and getattr(config, name) is not None:
            if not rest:
                coerce(raw, tp, field)  # raises, naming the fields to set instead
            nested.setdefault(name, []).append((rest, raw))
        elif _is_mapping(tp) and rest:
            current = dict(changes.get(name, getattr(config, name)) or {})
            base, _ = _strip_optional(tp)
            args = typing.get_args(base)
            vt = args[1] if len(args) == 2 else Any
            current[".".join(rest)] = coerce(raw, vt, field)
            changes[name] = current
        elif rest:
            raise ParamError(f"{field}: {prefix + name} is a {describe(tp)}, it has no fields")
        else:
            changes[name] = coerce(raw, tp, field)
    for name, sub in nested.items():
        changes[name] = _apply(getattr(config, name), sub, f"{prefix}{name}.")
    if not changes:
        return config
    try:
        return dataclasses.replace(config, **changes)  # type: ignore[type-var]
    except (ValueError, TypeError) as exc:
        what = ", ".join(f"{prefix}{k}" for k in changes)
        raise ParamError(f"{what}: {cls.__name__} refuses it: {exc}") from exc


def override(config: C, assignments: Iterable[str] | Mapping[str, Any], prefix: str = "") -> C:
    """`config` (a dataclass instance) with `assignments` applied: ``FIELD=VALUE`` strings or
    a mapping field -> value (nested mappings for nested fields). `prefix` is what the
    fields are called in messages (``node.``). ParamError if anything does not apply."""
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type)):
        items = _assignments(assignments)
        if not items:
            return config
        raise ParamError(f"{items[0][0]}: the config ({type(config).__name__}) is not a "
                         "dataclass, so it has no fields to set")
    pending = [(name.split("."), value) for name, value in _assignments(assignments)]
    return _apply(config, pending, prefix) if pending else config


def _split_node(
    assignments: Iterable[str] | Mapping[str, Any],
) -> tuple[list[tuple[str, Any]], list[tuple[str, Any]]]:
    """(the core config's assignments, the ``node.*`` ones without the prefix)."""
    core: list[tuple[str, Any]] = []
    own: list[tuple[str, Any]] = []
    for name, value in _assignments(assignments):
        if name.startswith(NODE + "."):
            own.append((name.removeprefix(NODE + "."), value))
        else:
            core.append((name, value))
    return core, own


def override_with_node(
    config: C, node: N, assignments: Iterable[str] | Mapping[str, Any]
) -> tuple[C, N]:
    """``node.FIELD=VALUE`` applied to `node` (the node's own settings), every other
    assignment to `config` (its core config)."""
    if NODE in _hints(type(config)):
        raise TypeError(f"{type(config).__name__} has a field {NODE!r}, which --set cannot "
                        "tell from the node's settings")
    core, own = _split_node(assignments)
    new_node = _apply(node, [(n.split("."), v) for n, v in own], NODE + ".") if own else node
    new_config = _apply(config, [(n.split("."), v) for n, v in core], "") if core else config
    return new_config, new_node


def override_node(node: N, assignments: Iterable[str] | Mapping[str, Any]) -> N:
    """For a node without a core config (the simulator, configured by its scenario file):
    every assignment must be ``node.FIELD=VALUE``."""
    core, own = _split_node(assignments)
    if core:
        raise ParamError(f"{core[0][0]}: this node has no such field; its settings are "
                         f"node.FIELD: {_known(type(node), NODE + '.')}")
    return _apply(node, [(n.split("."), v) for n, v in own], NODE + ".") if own else node


def settable(config: Any, node: Any = None) -> dict[str, str]:
    """Every field ``--set`` can address on a node with `config` (and `node` settings), with
    its expected type: what ``--set help`` lists."""
    out: dict[str, str] = {}
    if config is not None and dataclasses.is_dataclass(config):
        out.update({k: describe(t) for k, t in fields_of(type(config)).items()})
    if node is not None and dataclasses.is_dataclass(node):
        out.update({k: describe(t) for k, t in fields_of(type(node), NODE + ".").items()})
    return out


def published(config: Any, node: Any = None, **info: Any) -> dict[str, Any]:
    """What a node answers on ``admin/{service}/config``: `info` (the scenario, the method,
    ...), then ``config``, whose fields ``--set FIELD`` addresses, and ``node``, whose fields
    ``--set node.FIELD`` addresses (each left out when the node has none). ``dynobs status
    --config`` prints them as the ``--set`` names."""
    out = dict(info)
    if config is not None:
        out["config"] = config
    if node is not None:
        out[NODE] = node
    return out


def effective_assignments(reply: Mapping[str, Any]) -> dict[str, Any]:
    """A config reply of :func:`published` as ``--set`` names -> values (JSON form)."""
    out: dict[str, Any] = {}
    config, node = reply.get("config"), reply.get(NODE)
    if isinstance(config, Mapping):
        out.update(flatten(config))
    if isinstance(node, Mapping):
        out.update(flatten(node, NODE + "."))
    return out


# ---------------------------------------------------------------------------- command lines


def add_set_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """The repeatable ``--set FIELD=VALUE`` of every node; `what` says which config(s)."""
    parser.add_argument("--set", dest="set", action="append", default=[],
                        metavar="FIELD=VALUE",
                        help=f"override a field of {what} (repeatable; nested fields with "
                             "dots; the last one of a field wins)")


def apply_or_exit(parser: argparse.ArgumentParser, fn: Any, *args: Any) -> Any:
    """``fn(*args)``, with a ParamError (or a config's ValueError) as ``parser.error``: exit
    status 2 and the message, no traceback."""
    try:
        return fn(*args)
    except ValueError as exc:
        parser.error(f"--set: {exc}")


def to_set_args(params: Mapping[str, Any]) -> list[str]:
    """``["--set", "FIELD=VALUE", ...]`` for a params table (field -> value, nested tables
    for nested fields), in its order; :func:`override` parses each back to the same value."""
    argv: list[str] = []
    for name, value in flatten(params).items():
        argv += ["--set", f"{name}={format_value(value)}"]
    return argv


def set_items(argv: Sequence[str]) -> dict[str, str]:
    """The ``--set`` assignments of a command line, field -> value text, the last one of a
    field winning (what a node applies)."""
    out: dict[str, str] = {}
    for i, arg in enumerate(argv):
        if arg == "--set" and i + 1 < len(argv):
            name, value = split_assignment(argv[i + 1])
            out[name] = value
        elif arg.startswith("--set="):
            name, value = split_assignment(arg.removeprefix("--set="))
            out[name] = value
    return out
