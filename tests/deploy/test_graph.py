"""The service graph as data: every subscription has a publisher of the same type."""

from __future__ import annotations

import pytest

from deploy.graph import RUN_SETTINGS, GraphError, load_graph, parse_graph, resolve_key
from protocol import keys
from services.classifiers.node import INPUT_KEYS


@pytest.mark.parametrize("methods", [["mba"], ["sta", "mba", "cba1", "cba2"]])
def test_every_input_has_a_publisher_of_the_same_type(methods: list[str]) -> None:
    assert load_graph().expand(methods).check() == []


def test_without_classifiers_fusion_and_controller_are_pruned() -> None:
    g = load_graph().expand([])
    assert any("perception/*/objects" in p for p in g.check())
    pruned, dropped = g.prune()
    assert dropped == ["fusion", "controller"]
    assert pruned.check() == []


def test_the_spine_alone_is_consistent_without_optional_services() -> None:
    g = load_graph().expand(["mba"])
    assert g.without(s.name for s in g.services if s.optional).check() == []


def test_a_type_mismatch_and_a_missing_publisher_are_reported() -> None:
    g = parse_graph({"service": [
        {"name": "a", "module": "m.a", "outputs": [{"key": "sim/scan", "type": "Scan"}]},
        {"name": "b", "module": "m.b", "inputs": [{"key": "sim/scan", "type": "Pose"},
                                                   {"key": "map/pose", "type": "Pose"}]},
    ]})
    problems = g.check()
    assert any("wants Pose but a publishes sim/scan as Scan" in p for p in problems)
    assert any("input map/pose (Pose) has no publisher" in p for p in problems)


def test_wildcard_inputs_match_every_method() -> None:
    g = load_graph().expand(["x1", "x2"])
    assert {s.name for s, _ in g.publishers("perception/*/objects")} == {"x1", "x2"}


def test_classifier_template_inputs_are_the_node_input_keys() -> None:
    template = next(s for s in load_graph().services if s.per_method)
    graph_inputs = {(resolve_key(p.key), p.type) for p in template.inputs}
    node_inputs = {(key_of(keys.DEFAULT_ROBOT), t.TYPE) for key_of, t in INPUT_KEYS.values()}
    assert graph_inputs == node_inputs


def test_key_names_resolve_through_protocol_keys_only() -> None:
    assert resolve_key("sim/scan", "r2") == keys.scan("r2")
    assert resolve_key("perception/mba/objects") == keys.perception("mba")
    with pytest.raises(ValueError, match="unknown key name"):
        resolve_key("sim/scans")


def test_bad_graph_files_name_the_field() -> None:
    with pytest.raises(GraphError, match=r"service\[0\]: unknown field"):
        parse_graph({"service": [{"name": "a", "module": "m", "inptus": []}]}, "g.toml")
    with pytest.raises(GraphError, match=r"service\[0\].module"):
        parse_graph({"service": [{"name": "a"}]}, "g.toml")


def test_lockstep_waits_on_every_downstream_output() -> None:
    g = load_graph().expand(["mba"]).without(["fusion", "controller"])
    assert set(g.lockstep_keys()) == {keys.pose(), keys.points(), keys.features(),
                                      keys.perception("mba")}


# -------------------------------------------------------------------- parameters (issue #14)

SPINE = [{"name": "simulator", "module": "services.simulator.node",
          "outputs": [{"key": "sim/scan", "type": "Scan"}]},
         {"name": "{method}", "module": "services.classifiers.node", "per_method": True,
          "inputs": [{"key": "sim/scan", "type": "Scan"}],
          "outputs": [{"key": "perception/{method}/objects", "type": "ObjectReport"}]}]


def test_params_tables_are_parsed_flat_and_survive_expansion() -> None:
    g = parse_graph({"service": SPINE, "params": {
        "simulator": {"node": {"match_timeout_s": 2.0}},
        "mba": {"pemd": {"crossing_px": 12.0}, "clip_aware": False},
    }}, "g.toml")
    assert g.params_for("mba") == {"pemd.crossing_px": 12.0, "clip_aware": False}
    assert g.params_for("simulator") == {"node.match_timeout_s": 2.0}
    assert g.params_for("features") == {}
    expanded = g.expand(["mba", "kf"]).without(["kf"])
    assert expanded.params_for("mba") == g.params_for("mba")
    merged = expanded.with_params({"mba": {"clip_aware": True}, "kf": {"min_hits": 2}})
    assert merged.params_for("mba") == {"pemd.crossing_px": 12.0, "clip_aware": True}
    assert merged.params_for("kf") == {"min_hits": 2}
    assert g.params_for("mba") == {"pemd.crossing_px": 12.0, "clip_aware": False}  # unchanged


def test_params_of_an_unknown_service_name_it() -> None:
    with pytest.raises(GraphError, match=r"^g.toml: params.featurs: no service 'featurs' in "
                                         r"g.toml; one of .*mba.*simulator"):
        parse_graph({"service": SPINE, "params": {"featurs": {"min_beams": 3}}}, "g.toml")
    with pytest.raises(GraphError, match=r"params.simulator: expected a table"):
        parse_graph({"service": SPINE, "params": {"simulator": 3}}, "g.toml")
    # without a per-method template a method is no service either
    with pytest.raises(GraphError, match=r"params.mba: no service 'mba'"):
        parse_graph({"service": SPINE[:1], "params": {"mba": {"x": 1}}}, "g.toml")


def test_run_params_name_known_run_settings() -> None:
    spec = dict(SPINE[0], run_params={"node": {"pacing": "pacing"}, "node.linger": "linger"})
    g = parse_graph({"service": [spec]})
    assert g.service("simulator").run_params == (("node.pacing", "pacing"),
                                                 ("node.linger", "linger"))
    bad = dict(SPINE[0], run_params={"node.pacing": "pace"})
    with pytest.raises(GraphError, match=r"service\[0\].run_params.node.pacing: unknown run "
                                         r"setting 'pace'; one of pacing, await_keys"):
        parse_graph({"service": [bad]}, "g.toml")


def test_the_shipped_graph_declares_what_the_launcher_used_to_pass_by_name() -> None:
    g = load_graph()
    assert dict(g.service("simulator").run_params) == {
        "node.pacing": "pacing", "node.awaits": "await_keys",
        "node.await_timeout_s": "await_timeout_s", "node.controlled": "has_controller",
        "node.linger": "linger"}
    assert dict(g.service("fusion").run_params) == {"node.deadline_s": "fusion_deadline_s",
                                                    "vote_rule": "fusion_rule"}
    assert dict(g.service("controller").run_params) == {
        "treat_all_static": "treat_all_static", "node.deadline_s": "controller_deadline_s"}
    used = {setting for s in g.services for _, setting in s.run_params}
    assert used == set(RUN_SETTINGS)
