"""deploy/laser_dev.py: simulated moving-laser recordings through the bag pipeline, scored
against the simulator's truth."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from deploy import laser_dev
from services.types import Detection, PoseEstimate
from sim.simulation import Simulation
from sim.suites import get_suite


def test_the_room_walls_everything_in_and_the_laser_is_leg_trackers() -> None:
    scene = laser_dev.room_scene(get_suite("random", 1, 1000)[0])
    assert scene.sensor == laser_dev.LASER and scene.sensor.count == 768
    walls = {o.id: np.asarray(o.polygon) for o in scene.obstacles if o.id.startswith("wall-")}
    assert set(walls) == {"wall-south", "wall-north", "wall-west", "wall-east"}
    x0, x1 = walls["wall-west"][:, 0].max(), walls["wall-east"][:, 0].min()
    y0, y1 = walls["wall-south"][:, 1].max(), walls["wall-north"][:, 1].min()
    sim = Simulation(scene)
    while not sim.done:
        s = sim.step(None)
        assert x0 < s.robot_pose[0] < x1 and y0 < s.robot_pose[1] < y1
        for o in s.objects:
            if o.circle is not None:
                cx, cy, r = o.circle
                assert x0 < cx - r and cx + r < x1 and y0 < cy - r and cy + r < y1, o.id


def test_outputs_go_through_the_scan_pose_and_the_true_pose_to_the_simulator() -> None:
    """An output at (10, 0) px in the map builder's world, with the map builder at its origin:
    10 px ahead of the scanner; the true robot at (100, 50) facing +y puts it at (100, 60), and
    a laser mounted facing left of the travel (the scans were turned by 90°) at (90, 50)."""
    run = SimpleNamespace(detections={"m": [(Detection((10.0, 0.0), "dynamic", 1.0),), ()]},
                          poses=[PoseEstimate(0.0, 0.0, 0.0)] * 2)
    first = Simulation(get_suite("random", 1, 1000)[0]).step(None)
    sample = dataclasses.replace(first, robot_pose=(100.0, 50.0, math.pi / 2))
    got = laser_dev.reported_in_sim(run, "m", [sample, sample], 0.0, 20.0)
    assert got[0][0].center == pytest.approx((100.0, 60.0)) and got[0][0].label == "dynamic"
    assert got[1] == []
    turned = laser_dev.reported_in_sim(run, "m", [sample, sample], math.pi / 2, 20.0)
    assert turned[0][0].center == pytest.approx((90.0, 50.0))


def test_kf_finds_the_walkers_with_either_odometry() -> None:
    """Two dev scenes with walkers: kf (a tracker that reads every segment) hits most walker
    samples, which it only can if the outputs land where the walkers are."""
    for odometry in ("truth", "scan-matching"):
        doc = laser_dev.evaluate(1000, 2, odometry, methods=("kf",))
        kf = doc["methods"]["kf"]
        assert doc["scans"] == 120 and kf["tp"] + kf["fn"] > 0
        assert kf["recall"] > 0.5, (odometry, kf)


def test_only_dev_seeds_and_a_clear_error_for_others(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    with pytest.raises(ValueError, match="not dev data"):
        laser_dev.evaluate(2, 1)
    assert laser_dev.main(["--seed", "3", "--count", "1"]) == 2
    err = capsys.readouterr().err
    assert "seed 3 is not dev data" in err and "Traceback" not in err
    assert laser_dev.main(["--count", "0"]) == 2
    assert "at least one scene" in capsys.readouterr().err


def test_set_changes_fusion_and_a_bad_field_is_named(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    """Without duplicate suppression fused claims the walkers twice over (dev seed 1000's
    first scene): more false positives, the same true ones."""
    on = laser_dev.evaluate(1000, 1, "truth", methods=("kf", "fused"))["methods"]["fused"]
    off = laser_dev.evaluate(1000, 1, "truth", methods=("kf", "fused"),
                             fusion_set=["suppress_duplicates=false"])["methods"]["fused"]
    assert off["tp"] == on["tp"] and off["fp"] > on["fp"]
    assert laser_dev.main(["--count", "1", "--set", "no_such_field=1"]) == 2
    err = capsys.readouterr().err
    assert "no_such_field" in err and "Traceback" not in err
