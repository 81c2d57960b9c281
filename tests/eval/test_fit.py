"""``dynobs fit fusion``: the shipped evidence table and track model are what the command
writes on dev.

The held-out protocol (docs/evaluation.md): what fusion loads is fitted on dev scenes only, by
a command, and a test reruns it. Running every classifier over the shipped 350 scenes takes
minutes, so the command also writes the rows it fits on (deploy/fit_rows.py): here the shipped
files are refitted from the shipped rows byte for byte, the rows of five of the scenes are
made again from scratch, and on a small suite a fresh fit and a refit of its rows agree.
"""

from __future__ import annotations

import dataclasses
import json
import lzma
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deploy.cli import main
from deploy.fit import SHIPPED_ARGS
from deploy.fit_data import FIT_METHODS, collect
from deploy.fit_rows import ROWS_FILE, FitRows, quantised
from services.fusion.core import (
    EVIDENCE_FILE,
    TRACK_FEATURES,
    Fusion,
    FusionConfig,
    fitted_evidence,
    fitted_track_model,
    load_evidence,
)
from services.fusion.fit import (
    FOREST,
    FitSample,
    candidate_rows,
    export_forest,
    fit_config,
    fit_evidence,
    fit_track_model,
    track_fit_config,
    track_rows,
)
from services.fusion.track_model import TRACK_MODEL_FILE, load_track_model
from services.types import Detection, Label
from sim.families import FAMILIES
from sim.scoring import TruthFrame, TruthObject
from sim.suites import DEV_SEED, get_suite


@pytest.fixture(scope="module")
def shipped_rows() -> FitRows:
    return FitRows.read(ROWS_FILE)


def test_the_shipped_files_are_what_a_refit_of_the_shipped_rows_writes(
        tmp_path: Path, shipped_rows: FitRows) -> None:
    out, track_out = tmp_path / "evidence.toml", tmp_path / "track_model.json"
    assert main(["fit", "fusion", "--from-rows", "--out", str(out),
                 "--track-out", str(track_out)]) == 0
    assert out.read_text(encoding="utf-8") == EVIDENCE_FILE.read_text(encoding="utf-8")
    assert (track_out.read_text(encoding="utf-8")
            == TRACK_MODEL_FILE.read_text(encoding="utf-8"))
    table, bias = load_evidence(out)
    assert (table, bias) == fitted_evidence()
    cfg = FusionConfig()
    assert dict(cfg.evidence) == table and cfg.evidence_bias == bias
    assert load_track_model(track_out, TRACK_FEATURES) == (
        fitted_track_model()) == cfg.track_model
    command = "dynobs fit " + " ".join(SHIPPED_ARGS)
    assert shipped_rows.command == command
    for path in (out, track_out):
        assert f"`{command}`" in path.read_text(encoding="utf-8")


def test_the_shipped_rows_are_of_the_scenes_the_shipped_command_names(
        shipped_rows: FitRows) -> None:
    args = dict(zip(SHIPPED_ARGS[1::2], SHIPPED_ARGS[2::2], strict=True))
    random = [sc.name for sc in get_suite(args["--suite"], int(args["--count"]))]
    families = [sc.name for f in FAMILIES
                for sc in get_suite(f, int(args["--families"]), DEV_SEED)]
    assert shipped_rows.candidate_scenes == tuple(random)
    assert shipped_rows.track_scenes == (*random, *families)
    assert shipped_rows.methods == FIT_METHODS and shipped_rows.features == TRACK_FEATURES


def test_the_shipped_rows_are_what_the_classifiers_give_on_a_fresh_run(
        shipped_rows: FitRows) -> None:
    """The rows of the first and the last random scene and of each family's first scene,
    made again: every classifier over the scene, fusion voting by the shipped table."""
    names = [shipped_rows.candidate_scenes[0], shipped_rows.candidate_scenes[-1],
             *(f"{f}-{DEV_SEED}-000" for f in FAMILIES)]
    scenarios = {sc.name: sc for sc in get_suite("dev", len(shipped_rows.candidate_scenes))}
    scenarios.update({sc.name: sc for f in FAMILIES for sc in get_suite(f, 1, DEV_SEED)})
    picked = [scenarios[n] for n in names]
    scenes = collect(picked, list(FIT_METHODS))
    table, bias = fitted_evidence()
    track_cfg = track_fit_config(table, bias)
    for name, samples in zip(names, scenes, strict=True):
        X, y = track_rows([samples], track_cfg)
        want_X, want_y = shipped_rows.scene_tracks(name)
        np.testing.assert_array_equal(quantised(X), want_X, err_msg=name)
        np.testing.assert_array_equal(y.astype(np.uint8), want_y, err_msg=name)
        if name in shipped_rows.candidate_scenes:
            X, y = candidate_rows(samples, list(FIT_METHODS), fit_config())
            want_X, want_y = shipped_rows.scene_candidates(name)
            np.testing.assert_array_equal(quantised(X), want_X, err_msg=name)
            np.testing.assert_array_equal(y.astype(np.uint8), want_y, err_msg=name)


def test_a_fresh_fit_and_a_refit_of_its_rows_write_the_same_files(tmp_path: Path) -> None:
    fresh = [tmp_path / "fresh.toml", tmp_path / "fresh.json"]
    refit = [tmp_path / "refit.toml", tmp_path / "refit.json"]
    rows = tmp_path / "rows.xz"
    assert main(["fit", "fusion", "--suite", "dev", "--count", "2", "--families", "1",
                 "--out", str(fresh[0]), "--track-out", str(fresh[1]),
                 "--rows-out", str(rows)]) == 0
    assert main(["fit", "fusion", "--from-rows", str(rows), "--out", str(refit[0]),
                 "--track-out", str(refit[1])]) == 0
    for a, b in zip(fresh, refit, strict=True):
        assert a.read_bytes() == b.read_bytes()
    got = FitRows.read(rows)
    assert got.command == "dynobs fit fusion --suite dev --count 2 --families 1"
    assert got.track_scenes == (*got.candidate_scenes, *(f"{f}-{DEV_SEED}-000"
                                                         for f in FAMILIES))
    rows_again = tmp_path / "again.xz"
    got.write(rows_again)
    assert rows_again.read_bytes() == rows.read_bytes()  # the same rows, the same bytes


def test_a_broken_rows_file_is_named_and_refused(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "evidence.toml"
    for name, data in (("garbage.xz", b"not xz at all"),
                       ("truncated.xz", ROWS_FILE.read_bytes()[:5000]),
                       ("empty.xz", lzma.compress(b"{}\n"))):
        bad = tmp_path / name
        bad.write_bytes(data)
        assert main(["fit", "fusion", "--from-rows", str(bad), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and "not a fusion fit rows file" in err
        assert "Traceback" not in err and not out.exists()
    assert main(["fit", "fusion", "--from-rows", "--count", "3", "--out", str(out)]) == 2
    assert "--from-rows" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize(
    "suite", [["--suite", "random", "--seed", "2"], ["--suite", "test"], ["--suite", "paper"],
              ["--suite", "crossing"], ["--suite", "random:5:999"], ["--suite", "dev",
                                                                     "--seed", "3"]])
def test_fitting_refuses_data_that_is_not_dev(suite: list[str], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "evidence.toml"
    assert main(["fit", "fusion", *suite, "--out", str(out)]) == 2
    assert "--suite" in capsys.readouterr().err
    assert not out.exists()


def det(x: float, label: Label) -> Detection:
    return Detection(center=(x, 0.0), label=label, confidence=1.0)


def synthetic(n: int) -> list[FitSample]:
    """A walker at x=0 and a box at x=100: 'good' is always right, 'noisy' random."""
    rng = np.random.default_rng(0)
    objects = (TruthObject("w", True, circle=(0.0, 0.0, 3.0)),
               TruthObject("b", False, circle=(100.0, 0.0, 3.0)))
    samples = []
    for t in range(n):
        frame = TruthFrame(t, objects, frozenset({"w", "b"}), 0.0)
        noisy: list[Detection] = [det(0.0, "dynamic" if rng.random() < 0.5 else "static"),
                                  det(100.0, "dynamic" if rng.random() < 0.5 else "static")]
        reports = {"good": [det(0.0, "dynamic"), det(100.0, "static")], "noisy": noisy}
        samples.append(FitSample(reports=reports, omega_rad=0.0, frame=frame))
    return samples


def test_the_fit_reads_reliability_and_keeps_the_signs() -> None:
    fit = fit_evidence(synthetic(200), ["good", "noisy"])
    good, noisy = fit.evidence["good"], fit.evidence["noisy"]
    assert good[0] > 2.0 and good[1] < -2.0  # always right: strong both ways
    assert abs(noisy[0]) < 0.5 and abs(noisy[1]) < 0.5  # a coin: next to nothing
    assert fit.candidates == 400 and fit.dynamic == 200
    assert fit == fit_evidence(synthetic(200), ["good", "noisy"])
    assert all(v == round(v, 2) for pair in fit.evidence.values() for v in pair)


def test_a_broken_table_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "evidence.toml"
    for text in ("[evidence]\nbias = -1\n", "[evidence]\nbias = 'x'\n[evidence.methods]\n",
                 "[evidence]\nbias = 0\n[evidence.methods]\nkf = [1]\n", "not toml ="):
        bad.write_text(text, encoding="utf-8")
        with pytest.raises(ValueError, match="not a fusion evidence table"):
            load_evidence(bad)


def test_fit_cba_prints_the_threshold_figures_on_dev_only(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fit", "cba", "--suite", "random", "--count", "1", "--seed", "2"]) == 2
    assert "not dev data" in capsys.readouterr().err
    assert main(["fit", "cba", "--suite", "dev", "--count", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("1 scenes, ")
    for bound in ("3.5 px", "PEMD fired", "pick: speed", "median centroid scatter"):
        assert bound in out


def moving_scene(n: int, seed: int) -> list[FitSample]:
    """A walker moving 3 px/sample and a box standing still, both voted by a coin."""
    rng = np.random.default_rng(seed)
    samples = []
    for t in range(n):
        x = 3.0 * t
        objects = (TruthObject("w", True, circle=(x, 0.0, 3.0)),
                   TruthObject("b", False, circle=(0.0, 100.0, 3.0)))
        frame = TruthFrame(t, objects, frozenset({"w", "b"}), 0.0)
        coin = [det(x, "dynamic" if rng.random() < 0.5 else "static"),
                Detection(center=(0.0, 100.0), confidence=1.0,
                          label="dynamic" if rng.random() < 0.5 else "static")]
        samples.append(FitSample(reports={"noisy": coin}, omega_rad=0.0, frame=frame))
    return samples


def test_the_track_fit_reads_motion_when_the_votes_say_nothing() -> None:
    scenes = [moving_scene(30, seed) for seed in range(4)]
    evidence = fit_evidence([s for scene in scenes for s in scene], ["noisy"])
    fit = fit_track_model(scenes, evidence)
    assert fit.updates > 100 and 0 < fit.dynamic < fit.updates
    assert fit == fit_track_model(scenes, evidence)  # deterministic
    fusion = Fusion(FusionConfig(evidence=evidence.evidence, evidence_bias=evidence.bias,
                                 track_model=fit.model))
    for s in moving_scene(30, 99):  # a scene it was not fitted on
        out = fusion.update(s.reports, s.omega_rad)
    labels = {round(t.position[1]): t.label for t in out}
    assert labels == {0: "dynamic", 100: "static"}  # the coin said nothing; motion did


def test_the_exported_trees_predict_what_scikit_learn_predicts() -> None:
    from sklearn.ensemble import HistGradientBoostingClassifier

    rng = np.random.default_rng(1)
    X = rng.normal(size=(600, len(TRACK_FEATURES)))
    y = (X[:, 0] + X[:, 3] ** 2 - X[:, 7] > 0.5).astype(float)
    clf = HistGradientBoostingClassifier(**FOREST).fit(X, y)
    model = export_forest(clf, TRACK_FEATURES)
    Z = rng.normal(size=(200, len(TRACK_FEATURES)))
    got = np.array([model.log_odds(z) for z in Z])
    np.testing.assert_allclose(got, clf.decision_function(Z), rtol=0, atol=1e-9)


def test_the_track_model_file_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "track_model.json"
    path.write_text(fitted_track_model().to_json(["a header"]), encoding="utf-8")
    assert load_track_model(path, TRACK_FEATURES) == fitted_track_model()


def test_a_broken_track_model_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "track_model.json"
    good = json.loads(TRACK_MODEL_FILE.read_text(encoding="utf-8"))
    for text in ("{", "[]", json.dumps({**good, "features": ["age"]}),
                 json.dumps({**good, "base": "x"}), json.dumps({**good, "left": [[0]]}),
                 json.dumps({k: v for k, v in good.items() if k != "value"})):
        bad.write_text(text, encoding="utf-8")
        with pytest.raises(ValueError, match="track_model.json: not a fusion track model"):
            load_track_model(bad, TRACK_FEATURES)


def test_fit_fusion_settings_prints_every_setting_on_dev_only(
        capsys: pytest.CaptureFixture[str]) -> None:
    from deploy.fit_fusion_settings import settings

    assert main(["fit", "fusion-settings", "--suite", "dev", "--count", "1"]) == 0
    out = capsys.readouterr().out
    assert "dev seed 1001, 1 scenes" in out
    for label, _ in settings():
        row = next(line for line in out.splitlines() if line.strip().startswith(label))
        f1 = float(row[len("  ") + 44:].split()[0])
        assert 0.0 <= f1 <= 1.0, row
    assert main(["fit", "fusion-settings", "--suite", "random", "--seed", "2"]) == 2
    assert "not dev data" in capsys.readouterr().err


def test_collecting_in_two_processes_gives_what_one_gives() -> None:
    from deploy.fit_data import FIT_METHODS, collect
    from sim.suites import get_suite

    def same_scans(a: Any, b: Any) -> bool:  # FitSample leaves its scan out of ==
        return all(np.array_equal(getattr(a.scan, f.name), getattr(b.scan, f.name))
                   for f in dataclasses.fields(a.scan))

    scenarios = get_suite("dev", 2, 1000)
    one = collect(scenarios, FIT_METHODS, workers=1)
    two = collect(scenarios, FIT_METHODS, workers=2)
    assert len(one) == 2 and all(one)  # two scenes, each with samples
    assert one == two
    assert all(s.scan is not None and same_scans(s, t)
               for a, b in zip(one, two, strict=True) for s, t in zip(a, b, strict=True))


def test_the_fit_never_reads_the_model_it_replaces(monkeypatch: pytest.MonkeyPatch) -> None:
    """Collecting and fitting run with the shipped track model unreadable: what a fit
    records are fusion's inputs, so a change of :data:`TRACK_FEATURES` can be refitted."""
    from deploy.fit_data import FIT_METHODS, collect
    from services.fusion import core
    from sim.suites import get_suite

    def unreadable() -> Any:
        raise ValueError("track_model.json: features do not match")

    monkeypatch.setattr(core, "fitted_track_model", unreadable)
    with pytest.raises(ValueError, match="do not match"):
        FusionConfig()  # what the default reads
    scenes = collect(get_suite("dev", 1, 1000), FIT_METHODS, workers=1)
    evidence = fit_evidence([s for scene in scenes for s in scene], list(FIT_METHODS))
    assert fit_track_model(scenes, evidence).updates > 0


def test_a_negative_family_count_is_refused(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "evidence.toml"
    assert main(["fit", "fusion", "--families", "-1", "--out", str(out)]) == 2
    assert "--families" in capsys.readouterr().err
    assert not out.exists()


def test_fit_fusion_forest_refits_the_rows_per_tree_count_and_judges_on_another_dev_seed(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fit", "fusion-forest", "--count", "1", "--families", "0",
                 "--trees", "3,6"]) == 0
    out = capsys.readouterr().out
    assert "dev seed 1001" in out and "random 1 scenes" in out
    lines = [line.split() for line in out.splitlines() if "trees" in line and "random" in line
             and line.startswith("  ")]
    assert [line[0] for line in lines] == ["3", "6"]
    for line in lines:
        f1 = float(line[line.index("random") + 1])
        assert 0.0 <= f1 <= 1.0
    for bad in (["--seed", str(DEV_SEED)], ["--seed", "2"], ["--trees", "0"],
                ["--trees", "x"], ["--families", "-1"]):
        assert main(["fit", "fusion-forest", "--count", "1", *bad]) == 2
        assert "Traceback" not in capsys.readouterr().err


def test_fit_controller_settings_prints_every_setting_on_dev_only(
        capsys: pytest.CaptureFixture[str]) -> None:
    from deploy.fit_controller_settings import settings

    assert main(["fit", "controller-settings", "--seeds", "1000", "--count", "4"]) == 0
    out = capsys.readouterr().out
    assert "dev seeds 1000, 2 goal-driven scenes of 4 each" in out
    shipped = [line for line in out.splitlines() if "(shipped)" in line]
    assert len(shipped) == 1 and "reverse_speed_share 1, contact_depth_weight 4" in shipped[0]
    for label, _ in settings():
        row = next(line.strip() for line in out.splitlines()
                   if line.strip().startswith(label))
        collisions = row[len(label):].replace("(shipped)", "").split()[0]
        assert int(collisions) >= 0, row
    assert main(["fit", "controller-settings", "--seeds", "1000", "--count", "4",
                 "--grid", "track-prediction"]) == 0
    out = capsys.readouterr().out
    assert "near misses" in out
    shipped = [line for line in out.splitlines() if "(shipped)" in line]
    assert len(shipped) == 1 and "dynamic_hold_samples 0, velocity_std_gain 0" in shipped[0]
    assert len([line for line in out.splitlines() if "dynamic_hold_samples" in line]) == len(
        settings("track-prediction"))
    assert main(["fit", "controller-settings", "--seeds", "2"]) == 2
    assert "not dev data" in capsys.readouterr().err
