"""The service graph as data: every subscription has a publisher of the same type."""

from __future__ import annotations

import pytest

from deploy.graph import GraphError, load_graph, parse_graph, resolve_key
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
