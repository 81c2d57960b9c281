"""The status reply's fast paths give exactly what the general conversions give."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from services.runtime import KeyCounters, to_jsonable


@dataclasses.dataclass
class _Conf:
    rate_hz: float = 10.0
    keys: tuple[str, ...] = ("a", "b")


def test_to_jsonable_builtins_and_the_general_cases() -> None:
    value = {
        "s": "x", "i": 3, "b": True, "n": None, "f": 1.5, "inf": math.inf, "nan": math.nan,
        "neg": -math.inf, "t": (1, (2.0, math.nan)), "l": [{"k": 1}], 4: "int key",
        "np_f": np.float64(2.5), "np_i": np.int64(7), "np_nan": np.float64("nan"),
        "arr": np.array([1.0, np.inf]), "set": {"b", "a"}, "path": Path("/tmp/x"),
        "dc": _Conf(), "obj": object,
    }
    got = to_jsonable(value)
    assert got["s"] == "x" and got["i"] == 3 and got["b"] is True and got["n"] is None
    assert got["f"] == 1.5 and type(got["f"]) is float
    assert (got["inf"], got["nan"], got["neg"]) == ("inf", "nan", "-inf")
    assert got["t"] == [1, [2.0, "nan"]]
    assert got["l"] == [{"k": 1}] and got["4"] == "int key"
    assert got["np_f"] == 2.5 and type(got["np_f"]) is float
    assert got["np_i"] == 7 and type(got["np_i"]) is int
    assert got["np_nan"] == "nan"
    assert got["arr"] == [1.0, "inf"] and got["set"] == ["a", "b"] and got["path"] == "/tmp/x"
    assert got["dc"] == {"rate_hz": 10.0, "keys": ["a", "b"]}
    assert got["obj"] == repr(object)
    json.dumps(got, allow_nan=False)  # strict JSON


def test_key_counters_as_dict_is_asdict_and_a_copy() -> None:
    c = KeyCounters(received=5, published=2, rejected=1, dropped=3, far_stamps=4)
    c.rejected_by["decode"] = 1
    d = c.as_dict()
    assert d == dataclasses.asdict(c)
    assert list(d) == [f.name for f in dataclasses.fields(c)]
    c.rejected_by["robot"] = 2
    assert d["rejected_by"] == {"decode": 1}  # a snapshot, not the live dict
