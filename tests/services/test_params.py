"""``--set FIELD=VALUE`` (services.params) and every node's use of it; no Zenoh: each node's
``main`` is run with its ``run`` replaced, so what it would run with is what is checked."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pytest

from services.classifiers.mba.classifier import MbaConfig
from services.fusion.core import FusionConfig
from services.params import (
    ParamError,
    coerce,
    effective_assignments,
    fields_of,
    override,
    override_node,
    override_with_node,
    published,
    set_items,
    to_set_args,
)
from services.runtime import to_jsonable

REPO = Path(__file__).resolve().parents[2]
FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"


@dataclass(frozen=True)
class Inner:
    speed_px: float = 1.0
    steps: int = 3

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps: must be >= 1, got {self.steps}")


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    flag: bool = False
    name: str = "a"
    rule: Literal["x", "y"] = "x"
    limit: float = 1.0
    maybe: int | None = None
    pair: tuple[float, float] = (0.0, 0.0)
    names: tuple[str, ...] = ()
    weights: dict[str, float] = field(default_factory=dict)
    path: Path | None = None

    def __post_init__(self) -> None:
        if self.inner.steps > 10 and not self.flag:
            raise ValueError("inner.steps > 10 needs flag")


@dataclass(frozen=True)
class Timing:
    deadline_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.deadline_s > 0:
            raise ValueError(f"deadline_s: must be > 0, got {self.deadline_s}")


# -------------------------------------------------------------------------------- parsing


@pytest.mark.parametrize("text,value", [("true", True), ("False", False), ("1", True),
                                        ("0", False), ("yes", True), ("no", False)])
def test_bools_take_the_usual_words(text: str, value: bool) -> None:
    assert override(Outer(), [f"flag={text}"]).flag is value


def test_every_field_type_parses_from_text() -> None:
    c = override(Outer(), [
        "name=b c", "rule=y", "limit=inf", "maybe=4", "pair=1,2.5", "names=sta,mba",
        'weights={"sta": 2}', "path=/tmp/w.npz", "inner.speed_px=2.5", "inner.steps=7",
    ])
    assert (c.name, c.rule, c.limit, c.maybe) == ("b c", "y", math.inf, 4)
    assert c.pair == (1.0, 2.5) and c.names == ("sta", "mba")
    assert c.weights == {"sta": 2.0} and c.path == Path("/tmp/w.npz")
    assert c.inner == Inner(2.5, 7)
    assert override(c, ["maybe=none", "pair=[3, 4]", "names=", "limit=-1e-3"]) == Outer(
        inner=Inner(2.5, 7), name="b c", rule="y", limit=-1e-3, pair=(3.0, 4.0),
        weights={"sta": 2.0},
        path=Path("/tmp/w.npz"))


def test_the_last_assignment_wins_and_mapping_keys_are_fields() -> None:
    c = override(Outer(), ["limit=1", "limit=2", "weights.sta=1", "weights.mba=0.5"])
    assert c.limit == 2.0 and c.weights == {"sta": 1.0, "mba": 0.5}
    fused = override(FusionConfig(), ["weights.sta=3"])
    assert fused.weights["sta"] == 3.0
    assert fused.weights["mba"] == FusionConfig().weights["mba"]  # the others stay


def test_fields_that_must_agree_change_together() -> None:
    # One replace() per level with all its changes: flag and inner.steps are set at once.
    assert override(Outer(), ["inner.steps=11", "flag=true"]).inner.steps == 11
    with pytest.raises(ParamError, match=r"inner: Outer refuses it: inner.steps > 10"):
        override(Outer(), ["inner.steps=11"])


@pytest.mark.parametrize("item,message", [
    ("nope=1", r"nope: Outer has no field 'nope'; fields: inner.speed_px \(float\), "
               r"inner.steps \(int\), flag \(bool"),
    ("inner.nope=1", r"inner.nope: Inner has no field 'inner.nope'; fields: inner.speed_px"),
    ("limit=fast", r"limit: expected float, got 'fast'"),
    ("inner.steps=2.5", r"inner.steps: expected int, got '2.5'"),
    ("flag=maybe", r"flag: expected bool \(true/false\), got 'maybe'"),
    ("rule=z", r"rule: expected one of x\|y, got 'z'"),
    ("pair=1,2,3", r"pair: expected 2 values \(float, float\).*3 values"),
    ("maybe=x", r"maybe: expected int or none, got 'x'"),
    ("inner=1", r"inner: a Inner has fields of its own; set them one by one: inner.speed_px"),
    ("flag.x=1", r"flag.x: flag is a bool \(true/false\), it has no fields"),
    ("inner.steps=0", r"inner.steps: Inner refuses it: steps: must be >= 1, got 0"),
    ("limit", r"--set 'limit': expected FIELD=VALUE"),
    ("=1", r"expected FIELD=VALUE"),
])
def test_bad_assignments_name_the_field_and_what_it_takes(item: str, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        override(Outer(), [item])


def test_a_param_error_is_a_value_error() -> None:
    with pytest.raises(ValueError):
        override(Outer(), ["limit=x"])


def test_paper_classifier_configs_nest_and_keep_their_checks() -> None:
    c = override(MbaConfig(), ["pemd.crossing_px=2", "clip_aware=false",
                               "tracker.history_samples=20", "pemd.n_th_max=20"])
    assert c.pemd.crossing_px == 2.0 and not c.clip_aware and c.pemd.n_th_max == 20
    with pytest.raises(ParamError, match="must cover"):
        override(MbaConfig(), ["pemd.n_th_max=50"])
    assert "pemd.crossing_px" in fields_of(MbaConfig)


def test_node_settings_are_the_node_prefix() -> None:
    core, node = override_with_node(Outer(), Timing(), ["node.deadline_s=0.2", "limit=3"])
    assert node == Timing(0.2) and core.limit == 3.0
    with pytest.raises(ParamError, match=r"node.deadline_s: Timing refuses it"):
        override_with_node(Outer(), Timing(), ["node.deadline_s=0"])
    with pytest.raises(ParamError, match=r"node.nope: Timing has no field 'node.nope'; "
                                         r"fields: node.deadline_s \(float\)"):
        override_with_node(Outer(), Timing(), ["node.nope=1"])
    assert override_node(Timing(), ["node.deadline_s=1"]) == Timing(1.0)
    with pytest.raises(ParamError, match=r"deadline_s: this node has no such field; its "
                                         r"settings are node.FIELD: node.deadline_s"):
        override_node(Timing(), ["deadline_s=1"])


def test_a_config_that_is_no_dataclass_takes_no_sets() -> None:
    assert override({"a": 1}, []) == {"a": 1}
    with pytest.raises(ParamError, match="not a dataclass"):
        override({"a": 1}, ["a=2"])


# -------------------------------------------------------------------------- the other way


def test_params_tables_become_set_args_that_parse_back() -> None:
    params: dict[str, Any] = {"inner": {"speed_px": 2.0, "steps": 4}, "flag": True,
                              "name": "x,y", "limit": math.inf, "pair": [1, 2],
                              "names": ["a", "b"], "weights": {"sta": 2.5}, "maybe": 3}
    argv = to_set_args(params)
    assert argv[:4] == ["--set", "inner.speed_px=2.0", "--set", "inner.steps=4"]
    assert "limit=inf" in argv and 'names=["a", "b"]' in argv and "flag=true" in argv
    items = [argv[i + 1] for i in range(0, len(argv), 2)]
    assert override(Outer(), items) == override(Outer(), params)
    assert override(Outer(), items) == Outer(
        inner=Inner(2.0, 4), flag=True, name="x,y", limit=math.inf, pair=(1.0, 2.0),
        names=("a", "b"), weights={"sta": 2.5}, maybe=3)
    assert set_items(["x", "--set", "a=1", "--set=b.c=2", "--set", "a=3"]) == {"a": "3",
                                                                                "b.c": "2"}


def test_coerce_takes_toml_values_too() -> None:
    assert coerce(2, float) == 2.0 and isinstance(coerce(2, float), float)
    assert coerce(3.0, int) == 3
    assert coerce([1, 2], tuple[float, ...]) == (1.0, 2.0)
    with pytest.raises(ParamError):
        coerce(True, int)
    with pytest.raises(ParamError):
        coerce(1.5, int)


def test_the_published_config_reads_as_set_names() -> None:
    reply = to_jsonable(published(Outer(limit=math.inf), Timing(), scenario="s.toml"))
    assert reply["scenario"] == "s.toml"
    flat = effective_assignments(reply)
    assert flat["limit"] == "inf" and flat["inner.steps"] == 3
    assert flat["node.deadline_s"] == 0.05 and "scenario" not in flat


# -------------------------------------------------------------------------------- the nodes


class Ran(Exception):
    """Raised by the stand-in for a node's run(): carries what it was called with."""

    def __init__(self, *args: Any) -> None:
        super().__init__("ran")
        self.got = args


def ran_with(monkeypatch: pytest.MonkeyPatch, module: Any, argv: list[str]) -> tuple[Any, ...]:
    def fake_run(*args: Any, **kwargs: Any) -> int:
        raise Ran(*args, *kwargs.values())

    monkeypatch.setattr(module, "run", fake_run)
    with pytest.raises(Ran) as info:
        module.main(argv)
    return info.value.got


def test_features_node(monkeypatch: pytest.MonkeyPatch) -> None:
    from services.features import node
    from services.features.core import FeatureConfig

    config, _ = ran_with(monkeypatch, node, ["--set", "min_beams=3", "--set",
                                             "cone_slack=false"])
    assert config == FeatureConfig(min_beams=3, cone_slack=False)


def test_odometry_node_keeps_its_flag_as_an_alias(monkeypatch: pytest.MonkeyPatch) -> None:
    from services.odometry import node

    config, _ = ran_with(monkeypatch, node, ["--start", "10,20,90", "--window-samples", "7"])
    assert config.window_samples == 7 and config.start_pose[:2] == (10.0, 20.0)
    config, _ = ran_with(monkeypatch, node, ["--scenario", str(FIG18), "--window-samples", "7",
                                             "--set", "window_samples=9"])
    assert config.window_samples == 9  # --set after the alias wins


def test_fusion_node_aliases_and_node_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from services.fusion import node

    fusion, ncfg, _ = ran_with(monkeypatch, node, ["--rule", "unanimous", "--deadline-s", "2"])
    assert fusion.vote_rule == "unanimous" and ncfg.deadline_s == 2.0
    fusion, ncfg, _ = ran_with(monkeypatch, node, ["--set", "vote_rule=any", "--set",
                                                   "node.deadline_s=0.3", "--set",
                                                   "node.max_pending=5"])
    assert (fusion.vote_rule, ncfg.deadline_s, ncfg.max_pending) == ("any", 0.3, 5)
    fusion, ncfg, _ = ran_with(monkeypatch, node, [])
    assert fusion == FusionConfig() and ncfg == node.FusionNodeConfig()


def test_controller_node_aliases_and_node_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from services.controller import node

    goal, cfg, ncfg, _ = ran_with(monkeypatch, node, ["--scenario", str(FIG27),
                                                      "--treat-all-static", "--deadline-s", "1"])
    assert cfg.treat_all_static and ncfg.deadline_s == 1.0
    _, cfg2, ncfg2, _ = ran_with(monkeypatch, node, [
        "--scenario", str(FIG27), "--set", "treat_all_static=true", "--set",
        "node.deadline_s=1", "--set", "safety_margin_px=3"])
    assert cfg2 == override(cfg, ["safety_margin_px=3"]) and ncfg2 == ncfg
    _, plain, _, _ = ran_with(monkeypatch, node, ["--scenario", str(FIG27)])
    assert not plain.treat_all_static and plain.robot_radius_px == cfg.robot_radius_px


def test_simulator_node_flags_are_aliases_of_its_settings(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from services.simulator import node

    _, _, old = ran_with(monkeypatch, node, [str(FIG18), "--lockstep", "--await", "a/b",
                                             "--await", "c/d", "--await-timeout-s", "3",
                                             "--controlled", "--linger"])
    _, _, new = ran_with(monkeypatch, node, [str(FIG18), "--set", "node.pacing=lockstep",
                                             "--set", "node.awaits=a/b,c/d", "--set",
                                             "node.await_timeout_s=3", "--set",
                                             "node.controlled=true", "--set",
                                             "node.linger=true"])
    assert old == new == node.SimulatorNodeConfig(
        pacing="lockstep", awaits=("a/b", "c/d"), await_timeout_s=3.0, controlled=True,
        linger=True)
    _, _, rt = ran_with(monkeypatch, node, [str(FIG18), "--realtime"])
    assert rt == node.SimulatorNodeConfig(pacing="realtime")


@pytest.mark.parametrize("method,item,check", [
    ("mba", "pemd.crossing_px=2", lambda c: c.pemd.crossing_px == 2.0),
    ("sta", "decision_threshold=0.6", lambda c: c.decision_threshold == 0.6),
    ("cba1", "classify.pemd.n_th_min=3", lambda c: c.classify.pemd.n_th_min == 3),
    ("cba2", "gk.n_clusters=6", lambda c: c.gk.n_clusters == 6),
    ("kf", "min_hits=5", lambda c: c.min_hits == 5),
])
def test_classifier_node_sets_every_methods_config(
    monkeypatch: pytest.MonkeyPatch, method: str, item: str, check: Any,
) -> None:
    from services.classifiers import node

    classifier, _, sets = ran_with(monkeypatch, node, ["--method", method, "--set", item])
    assert classifier.name == method and check(classifier.config)
    assert sets == [item]  # kept for a swap back to this method
    assert node.settings(classifier)["config"] == classifier.config


def test_a_swap_to_the_start_method_keeps_its_sets() -> None:
    from services.classifiers.node import SwapRequest, build_classifier

    assert build_classifier(SwapRequest("kf"), "kf", ["min_hits=5"]).config.min_hits == 5
    with pytest.raises(ParamError, match="min_hitz: KfConfig has no field"):
        build_classifier(SwapRequest("kf"), "kf", ["min_hitz=5"])


NODES = ["services.simulator.node", "services.odometry.node", "services.features.node",
         "services.classifiers.node", "services.fusion.node", "services.controller.node"]


@pytest.mark.parametrize("module", NODES)
def test_every_node_takes_set_and_refuses_a_bad_one_with_status_2(module: str) -> None:
    from concurrent.futures import ThreadPoolExecutor

    needs = {"services.simulator.node": [str(FIG18)],
             "services.odometry.node": ["--scenario", str(FIG18)],
             "services.classifiers.node": ["--method", "mba"],
             "services.controller.node": ["--scenario", str(FIG27)]}.get(module, [])
    # Both at once (each pays for its imports); neither reaches the network.
    with ThreadPoolExecutor(max_workers=2) as pool:
        help_run, bad_run = (pool.submit(
            subprocess.run, [sys.executable, "-m", module, *args], capture_output=True,
            text=True, cwd=REPO, timeout=60)
            for args in (["--help"], [*needs, "--set", "node.nosuch=1"]))
        help_text, bad = help_run.result(), bad_run.result()
    assert help_text.returncode == 0 and "--set FIELD=VALUE" in help_text.stdout
    assert bad.returncode == 2, bad.stderr
    assert "nosuch" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
