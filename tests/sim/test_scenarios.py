"""The paper's scenes and the rotation scenes: they load, run, and show what the captions say.

Sensor numbering (design §3): 11 ahead, 12–22 left, 0–10 right, 23 behind. "Near" below means
under 40 px, the lower end of the medium class that fig3c's [9, 9] VOC implies at 3.2
px/sample (nine far and nine medium samples span ~58 px below the 100 px max range).
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from sim.generator import GeneratorConfig, goal_suite
from sim.scenario import Scenario, load_scenario
from sim.simulation import SimSample, Simulation
from sim.suites import SUITES, get_suite, is_dev, scenario_paths
from sim.world import ObjectState

PAPER_STEMS = {
    "fig3a", "fig3b", "fig3c", "fig7", "fig8a", "fig8b", "fig9", "fig18", "fig19", "fig20",
    "fig21", "fig22", "fig23", "fig24", "fig25", "fig27", "fig28",
}
NEAR_PX = 40.0
ROTATING_RAD = math.radians(2.0)  # design §7


@cache
def scenario(name: str) -> Scenario:
    for suite in ("paper", "rotation"):
        for path in scenario_paths(suite):
            if path.stem == name:
                return load_scenario(path)
    raise KeyError(name)


@cache
def run(name: str) -> tuple[SimSample, ...]:
    sim = Simulation(scenario(name))
    out = []
    while not sim.done:
        out.append(sim.step())
    return tuple(out)


def owner(sample: SimSample, beam: int) -> str | None:
    return sample.beam_owner[beam]


def state(sample: SimSample, obj_id: str) -> ObjectState:
    return next(o for o in sample.objects if o.id == obj_id)


def polygon_of(st: ObjectState) -> np.ndarray:
    assert st.polygon is not None, st.id
    return np.asarray(st.polygon)


def circle_of(st: ObjectState) -> tuple[float, float, float]:
    assert st.circle is not None, st.id
    return st.circle


def sudden_near(samples: tuple[SimSample, ...], beam: int, obj_id: str) -> int | None:
    """First sample at which `beam` sees `obj_id` near after free space the sample before."""
    for prev, cur in zip(samples, samples[1:], strict=False):
        if (owner(prev, beam) is None and owner(cur, beam) == obj_id
                and cur.ranges_px[beam] < NEAR_PX):
            return cur.seq
    return None


def long_axis(polygon: np.ndarray) -> np.ndarray:
    centred = polygon - polygon.mean(axis=0)
    _, _, vt = np.linalg.svd(centred)
    return np.asarray(vt[0])


def cos_between(a: np.ndarray, b: np.ndarray) -> float:
    return abs(float(a @ b) / float(np.linalg.norm(a) * np.linalg.norm(b)))


# ------------------------------------------------------------------------------- all files

ALL_FILES = [*scenario_paths("paper"), *scenario_paths("rotation")]


def test_paper_suite_holds_exactly_the_figures() -> None:
    assert {p.stem for p in scenario_paths("paper")} == PAPER_STEMS
    assert [p.stem for p in scenario_paths("paper")][:4] == ["fig3a", "fig3b", "fig3c", "fig7"]
    assert 4 <= len(scenario_paths("rotation")) <= 6


@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.stem)
def test_file_loads_and_runs_to_the_end(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.description and "\n" not in sc.description
    if path.parent.name == "paper":
        assert "Fig." in sc.description
    # Long enough to show the event, short enough to stay a quick test; a goal-driven scene
    # runs until the robot can reach its goal.
    assert 10 <= sc.samples <= (140 if sc.robot.goal is not None else 90)
    samples = run(sc.name)
    assert [s.seq for s in samples] == list(range(sc.samples))
    assert sc.robot.radius == 5.0
    assert sc.sensor.count == 24 and sc.sensor.max_range == 100.0
    assert 2.0 <= sc.robot.speed <= 5.0
    for obstacle in sc.obstacles:
        if obstacle.velocity is not None:
            assert 3.0 <= math.hypot(*obstacle.velocity) <= 6.0, obstacle.id
        if obstacle.speed is not None:
            assert 3.0 <= obstacle.speed <= 6.0, obstacle.id


@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.stem)
def test_scripted_scenes_are_collision_free(path: Path) -> None:
    if scenario(path.stem).robot.script is None:
        pytest.skip("goal-driven: collisions are the controller's business")
    assert run(path.stem)[-1].collisions == 0


# --------------------------------------------------------------------------- captions


def test_fig3c_static_wall_enters_range_far_and_closes_at_robot_speed() -> None:
    samples = run("fig3c")
    r11 = np.array([s.ranges_px[11] for s in samples])
    first = int(np.argmax(np.isfinite(r11)))
    assert first > 0 and np.all(np.isinf(r11[:first]))  # from beyond max range
    assert r11[first] >= 90.0  # first sighting far
    seen = r11[first:]
    assert np.all(np.isfinite(seen))  # then seen every sample
    assert {owner(s, 11) for s in samples[first:]} == {"wall"}
    steps = -np.diff(seen)
    assert np.median(steps) == pytest.approx(3.2, abs=0.3)
    assert np.all(np.abs(steps - 3.2) < 2.5)  # noise 0.5 px per reading
    # ≳ 60 px of approach before near (fig3c's VOC [9, 9]), ending well inside near.
    assert seen[0] - NEAR_PX >= 55.0 and seen[-1] < 15.0
    assert not state(samples[-1], "wall").dynamic


def test_fig3a_transverse_walker_appears_suddenly_near_on_sensor_11() -> None:
    samples = run("fig3a")
    t = sudden_near(samples, 11, "walker")
    assert t is not None
    assert all(owner(s, 11) is None for s in samples[:t])  # never far or medium before
    assert state(samples[t], "walker").dynamic
    vx, vy = state(samples[t], "walker").velocity
    assert abs(vy) < 1e-9 and abs(vx) >= 3.0  # transverse to the robot's +y heading


def test_fig3b_parallel_walker_closes_at_robot_plus_walker_speed() -> None:
    samples = run("fig3b")
    r11 = np.array([s.ranges_px[11] for s in samples])
    first = int(np.argmax(np.isfinite(r11)))
    assert first > 0 and r11[first] >= 90.0
    assert {owner(s, 11) for s in samples[first:]} == {"walker"}
    steps = -np.diff(r11[first:])
    assert np.median(steps) == pytest.approx(3.2 + 5.0, abs=0.5)


def test_fig7_two_objects_with_free_space_between_on_sensor_11() -> None:
    s = run("fig7")[0]
    assert owner(s, 11) is None
    right = {owner(s, k) for k in (7, 8, 9, 10)}
    left = {owner(s, k) for k in (12, 13, 14)}
    assert right == {"A"} and left == {"B"}
    assert owner(s, 6) is None and owner(s, 15) is None


@pytest.mark.parametrize("t", [0, 15, 29])
def test_fig8a_occlusion_shows_as_a_range_jump_between_11_and_12(t: int) -> None:
    s = run("fig8a")[t]
    assert [owner(s, k) for k in range(8, 15)] == [None, "A", "A", "A", "B", "B", None]
    assert s.ranges_px[11] - s.ranges_px[12] > 15.0
    assert state(s, "A").dynamic and state(s, "B").dynamic


@pytest.mark.parametrize("t", [0, 15, 29])
def test_fig8b_increase_then_decrease_over_sensors_9_to_13(t: int) -> None:
    s = run("fig8b")[t]
    r = s.ranges_px
    assert [owner(s, k) for k in range(8, 15)] == [None, "A", "A", "A", "B", "B", None]
    assert r[9] < r[10] < r[11] and r[11] > r[12] > r[13]
    assert state(s, "A").dynamic and state(s, "B").dynamic


def test_fig9_static_box_suddenly_near_on_sensor_5_with_sensor_6_comparable() -> None:
    samples = run("fig9")
    t = sudden_near(samples, 5, "box")
    assert t is not None
    s = samples[t]
    assert owner(s, 6) == "box" and abs(s.ranges_px[6] - s.ranges_px[5]) < 5.0
    assert not state(s, "box").dynamic


def test_fig20_walker_suddenly_near_on_sensor_5_with_sensor_6_not_comparable() -> None:
    samples = run("fig20")
    t = sudden_near(samples, 5, "walker")
    assert t is not None
    s = samples[t]
    assert owner(s, 6) is None
    assert state(s, "walker").dynamic


def test_fig18_walker_on_sensors_13_and_14_amidst_five_static() -> None:
    samples = run("fig18")
    statics = [o for o in scenario("fig18").obstacles if not o.moving]
    assert len(statics) == 5 and len(scenario("fig18").obstacles) == 6
    both = [s.seq for s in samples if owner(s, 13) == owner(s, 14) == "walker"]
    assert both
    assert state(samples[both[0]], "walker").dynamic
    # It is on the left while they see it.
    assert all(owner(samples[t], k) != "walker" for t in both for k in range(0, 11))


def test_fig19_right_walker_on_10_before_left_walker_on_12() -> None:
    sc = scenario("fig19")
    samples = run("fig19")
    assert sum(o.moving for o in sc.obstacles) == 2 and len(sc.obstacles) == 5
    assert sc.robot.speed == 2.7
    assert owner(samples[0], 10) is None and owner(samples[0], 12) is None  # Fig. 19(a)
    t10 = next(s.seq for s in samples if owner(s, 10) == "walker-right")
    t12 = next(s.seq for s in samples if owner(s, 12) == "walker-left")
    assert t10 < t12


def test_fig21_rear_walker_seen_while_the_robot_rotates() -> None:
    samples = run("fig21")
    rear = {20, 21, 22, 23, 0, 1, 2}
    hits = [s for s in samples
            if abs(s.robot_velocity[1]) > ROTATING_RAD
            and any(owner(s, k) == "walker" for k in rear)]
    assert len(hits) >= 3
    assert all(not o.moving for o in scenario("fig21").obstacles if o.id != "walker")


def test_fig22_two_objects_move_along_their_edges_one_across() -> None:
    sc = scenario("fig22")
    samples = run("fig22")
    assert sum(o.moving for o in sc.obstacles) == 3 and len(sc.obstacles) == 5
    for obj_id, parallel in (("1", True), ("2", True), ("3", False)):
        st = state(samples[5], obj_id)
        c = cos_between(long_axis(polygon_of(st)), np.array(st.velocity))
        assert (c > 0.99) if parallel else (c < 0.01), obj_id
        assert any(owner(s, k) == obj_id for s in samples for k in range(24)), obj_id


def test_fig23_thin_static_walls_and_two_dynamic() -> None:
    sc = scenario("fig23")
    samples = run("fig23")
    # The outlier of Fig. 23(b) ("post") is not one of the five objects; the classifier
    # tests judge it.
    by_id = {o.id: o for o in sc.obstacles if not o.id.startswith("post")}
    assert sorted(by_id) == ["1", "2", "3", "4", "5"]
    for obj_id in ("1", "3", "5"):
        assert not by_id[obj_id].moving
        poly = np.array(by_id[obj_id].polygon)
        extent = np.ptp(poly @ np.c_[long_axis(poly), [-long_axis(poly)[1], long_axis(poly)[0]]],
                        axis=0)
        assert 30.0 <= extent[0] <= 45.0 and extent[1] <= 5.0, obj_id
    st2, st4 = state(samples[3], "2"), state(samples[3], "4")
    assert cos_between(long_axis(polygon_of(st2)), np.array(st2.velocity)) > 0.99  # along edge
    assert cos_between(long_axis(polygon_of(st4)), np.array(st4.velocity)) < 0.01  # across edge
    seen = {owner(s, k) for s in samples for k in range(24)}
    assert {"1", "2", "3", "4", "5"} <= seen
    # Close enough for the ring to see each object with several sensors (Fig. 23b's
    # well-populated clouds): the two walls abeam with at least four at once.
    for obj_id, beams in (("1", 4), ("5", 4), ("3", 2), ("4", 2)):
        assert max(sum(o == obj_id for o in s.beam_owner) for s in samples) >= beams, obj_id


def test_fig24_paths_crisscross_within_a_few_samples_without_touching() -> None:
    samples = run("fig24")
    a = np.array([state(s, "A").circle for s in samples])
    b = np.array([state(s, "B").circle for s in samples])
    apart = np.hypot(*(a[:, None, :2] - b[None, :, :2]).transpose(2, 0, 1))
    ta, tb = np.unravel_index(np.argmin(apart), apart.shape)
    assert apart[ta, tb] < 5.0 and abs(int(ta) - int(tb)) <= 5  # same place, few samples apart
    assert np.all(np.hypot(*(a[:, :2] - b[:, :2]).T) > a[:, 2] + b[:, 2])  # never overlap
    seen_a = {s.seq for s in samples if "A" in s.beam_owner}
    seen_b = {s.seq for s in samples if "B" in s.beam_owner}
    assert any({t, t + 1, t + 2, t + 3, t + 4} & seen_a and {t, t + 1, t + 2, t + 3, t + 4}
               & seen_b for t in range(len(samples)))
    assert sum(not o.moving for o in scenario("fig24").obstacles) == 2
    # Far enough apart at every instant for the ring to tell them apart (two beams or more).
    assert np.min(np.hypot(*(a[:, :2] - b[:, :2]).T)) > 15.0


def test_fig25_labels_run_clockwise_three_dynamic() -> None:
    sc = scenario("fig25")
    s = run("fig25")[0]
    x, y, theta = s.robot_pose
    clockwise_from_left = []
    for obj_id in ("1", "2", "3", "4", "5"):
        cx, cy = np.asarray(state(s, obj_id).polygon).mean(axis=0)
        bearing = math.degrees(math.atan2(cy - y, cx - x) - theta)
        clockwise_from_left.append((90.0 - bearing) % 360.0)
    assert clockwise_from_left == sorted(clockwise_from_left)
    assert {o.id for o in sc.obstacles if o.moving} == {"1", "2", "4"}
    samples = run("fig25")
    for obj_id in ("1", "2", "4"):  # each moves across its long (visible) edge
        st = state(samples[3], obj_id)
        assert cos_between(long_axis(polygon_of(st)), np.array(st.velocity)) < 0.01, obj_id
    for obj_id in ("1", "2", "3", "4", "5"):  # each seen by at least three sonars at once
        assert max(sum(o == obj_id for o in s.beam_owner) for s in samples) >= 3, obj_id


def test_fig27_goal_driven_two_walkers_in_quick_succession_on_collision_course() -> None:
    sc = scenario("fig27")
    samples = run("fig27")
    assert sc.robot.goal is not None
    assert sum(o.moving for o in sc.obstacles) == 2
    closest = []
    for obj_id in ("walker-1", "walker-2"):
        gaps = [math.dist(circle_of(state(s, obj_id))[:2], s.robot_pose[:2]) for s in samples]
        closest.append(int(np.argmin(gaps)))
        assert min(gaps) < circle_of(state(samples[0], obj_id))[2] + sc.robot.radius
    assert 0 < closest[1] - closest[0] <= 15
    assert samples[-1].collisions == 2  # straight pursuit meets both: avoidance is needed


def test_fig28_collinear_visible_edges_close_together() -> None:
    samples = run("fig28")
    for s in samples:
        a, b = np.asarray(state(s, "A").polygon), np.asarray(state(s, "B").polygon)
        assert a[:, 1].min() == pytest.approx(b[:, 1].min())  # facing edges on one line
        gap = b[:, 0].min() - a[:, 0].max()
        assert 5.0 <= gap <= 30.0
    both = [s for s in samples if {"A", "B"} <= set(s.beam_owner)]
    assert len(both) >= len(samples) // 2
    assert any(state(s, "B").dynamic for s in samples)
    assert not any(state(s, "A").dynamic for s in samples)


# ---------------------------------------------------------------------------- rotation


@pytest.mark.parametrize("path", scenario_paths("rotation"), ids=lambda p: p.stem)
def test_rotation_scene_turns_a_lot_among_static_and_dynamic(path: Path) -> None:
    sc = scenario(path.stem)
    samples = run(path.stem)
    assert sc.robot.script is not None
    rotating = sum(abs(s.robot_velocity[1]) > ROTATING_RAD for s in samples)
    assert rotating >= 10
    statics = {o.id for o in sc.obstacles if not o.moving}
    dynamics = {o.id for o in sc.obstacles if o.moving}
    assert statics and dynamics
    seen_while_turning = {o for s in samples if abs(s.robot_velocity[1]) > ROTATING_RAD
                          for o in s.beam_owner if o}
    assert seen_while_turning & statics and seen_while_turning & dynamics


# ------------------------------------------------------------------------------ suites


def test_suites() -> None:
    assert SUITES == ("paper", "rotation", "random", "goal", "dev", "test", "crossing",
                      "long-edge", "turning")
    assert [sc.name for sc in get_suite("paper")] == [p.stem for p in scenario_paths("paper")]
    assert len(get_suite("rotation")) == len(scenario_paths("rotation"))
    assert get_suite("random:3:5") == get_suite("random", count=3, seed=5)
    assert len(get_suite("random:2")) == 2
    for bad in ("nope", "paper:3", "random:x", "random:1:2:3"):
        with pytest.raises(ValueError, match="suite"):
            get_suite(bad)
    with pytest.raises(ValueError, match="count"):
        get_suite("random:3", count=4)
    with pytest.raises(ValueError, match="suite"):
        get_suite("paper", count=3)


def test_goal_suite_is_the_goal_driven_scenes_of_random_in_order() -> None:
    random_scenes = get_suite("random", 40, 2)
    goal = get_suite("goal", 12, 2)
    assert [s.name for s in goal] == [s.name for s in random_scenes
                                      if s.robot.goal is not None][:12]
    assert goal == [s for s in random_scenes if s.robot.goal is not None][:12]
    assert get_suite("goal:3:1000") == get_suite("goal", count=3, seed=1000)
    assert [s.name for s in get_suite("goal", 3)] == [s.name for s in goal[:3]]  # seed 2
    assert not is_dev("goal", 5, 2) and not is_dev("goal", 5, 3) and is_dev("goal", 5, 1000)
    assert get_suite("goal", 0, 2) == []
    with pytest.raises(ValueError, match="scripted_probability"):
        goal_suite(1, 2, GeneratorConfig(scripted_probability=1.0))
