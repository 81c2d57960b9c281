"""The scenario loader: design §6 files in, errors that name the file, the key and why."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from sim.scenario import (
    ObstacleSpec,
    RobotSpec,
    Scenario,
    ScenarioError,
    SensorSpec,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
)

EXAMPLE = """\
name = "fig18"
description = "One walker on the left amidst five static objects (paper Fig. 18)"
samples = 80
seed = 7

[sensor]
count = 24
cone_deg = 10
max_range = 100
noise_std = 0.5

[robot]
radius = 5
start = [200.0, 40.0, 90.0]
speed = 3.2
goal = [200.0, 380.0]

[[obstacle]]
id = "box-1"
polygon = [[150, 120], [170, 120], [170, 180], [150, 180]]

[[obstacle]]
id = "walker-1"
circle = [120.0, 200.0, 6.0]
velocity = [3.0, 0.0]

[[obstacle]]
id = "walker-2"
circle = [120.0, 260.0, 6.0]
path = [[120, 260], [260, 260]]
speed = 4.0
loop = true
"""


def write(tmp_path: Path, text: str, name: str = "fig18.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def error_of(tmp_path: Path, text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    return str(info.value)


def test_example_loads_with_paper_defaults(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, EXAMPLE))
    assert s.name == "fig18" and s.samples == 80 and s.seed == 7
    assert s.sample_period_s == 0.1
    assert s.sensor == SensorSpec()  # the file repeats the paper's ring
    assert s.sensor.count == 24 and s.sensor.cone_deg == 10.0 and s.sensor.fov_deg == 360.0
    assert s.robot.radius == 5.0 and s.robot.start == (200.0, 40.0, 90.0)
    assert s.robot.goal == (200.0, 380.0) and s.robot.script is None
    assert [o.id for o in s.obstacles] == ["box-1", "walker-1", "walker-2"]
    assert s.obstacles[0].polygon is not None and len(s.obstacles[0].polygon) == 4
    assert s.obstacles[1].velocity == (3.0, 0.0)
    assert s.obstacles[2].path == ((120.0, 260.0), (260.0, 260.0)) and s.obstacles[2].loop
    assert s.source.endswith("fig18.toml")


def test_sensor_table_is_optional(tmp_path: Path) -> None:
    text = EXAMPLE.replace(
        "[sensor]\ncount = 24\ncone_deg = 10\nmax_range = 100\nnoise_std = 0.5\n", ""
    )
    assert "[sensor]" not in text
    assert load_scenario(write(tmp_path, text)).sensor == SensorSpec()


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        # unknown keys at every level
        ("seed = 7", "seed = 7\ncolour = 3", "fig18.toml: colour: unknown key"),
        ("noise_std = 0.5", "noise_std = 0.5\nnoise = 1", "fig18.toml: sensor.noise: unknown key"),
        ("radius = 5", "radius = 5\nwheels = 2", "fig18.toml: robot.wheels: unknown key"),
        ('id = "box-1"', 'id = "box-1"\nmass = 2', "fig18.toml: obstacle[0].mass: unknown key"),
        # missing keys
        ("samples = 80\n", "", "fig18.toml: samples: missing required key"),
        ("start = [200.0, 40.0, 90.0]\n", "", "fig18.toml: robot.start: missing required key"),
        ('id = "box-1"\n', "", "fig18.toml: obstacle[0].id: missing required key"),
        # wrong types
        ("samples = 80", 'samples = "80"', "fig18.toml: samples: expected an integer, got string"),
        ("samples = 80", "samples = 80.0", "fig18.toml: samples: expected an integer, got float"),
        ("count = 24", "count = true", "fig18.toml: sensor.count: expected an integer"),
        ("max_range = 100", "max_range = true", "fig18.toml: sensor.max_range: expected a number"),
        ("start = [200.0, 40.0, 90.0]", "start = [200.0, 40.0]",
         "fig18.toml: robot.start: expected 3 elements, got 2"),
        ("start = [200.0, 40.0, 90.0]", 'start = [200.0, "x", 90.0]',
         "fig18.toml: robot.start[1]: expected a number, got string"),
        ("circle = [120.0, 200.0, 6.0]", "circle = 6.0",
         "fig18.toml: obstacle[1].circle: expected an array, got float"),
        ("loop = true", "loop = 1", "fig18.toml: obstacle[2].loop: expected a boolean"),
        # bad values
        ("circle = [120.0, 260.0, 6.0]", "circle = [120.0, 260.0, -6.0]",
         "fig18.toml: obstacle[2].circle: radius must be > 0"),
        ("polygon = [[150, 120], [170, 120], [170, 180], [150, 180]]",
         "polygon = [[150, 120], [170, 120]]",
         "fig18.toml: obstacle[0].polygon: needs at least 3 vertices, got 2"),
        ("polygon = [[150, 120], [170, 120], [170, 180], [150, 180]]",
         "polygon = [[0, 0], [1, 1], [2, 2]]", "fig18.toml: obstacle[0].polygon: has zero area"),
        ('id = "walker-2"', 'id = "box-1"', "fig18.toml: obstacle[2].id: duplicate id 'box-1'"),
        ("samples = 80", "samples = 0", "fig18.toml: samples: must be >= 1"),
        ("seed = 7", "seed = -1", "fig18.toml: seed: must be >= 0"),
        ("count = 24", "count = 0", "fig18.toml: sensor.count: must be >= 1"),
        ("cone_deg = 10", "cone_deg = 16", "fig18.toml: sensor.cone_deg: must be in [0, 360/count"),
        ("cone_deg = 10", "cone_deg = -1", "fig18.toml: sensor.cone_deg: must be in [0, 360/count"),
        ("noise_std = 0.5", "noise_std = -0.5", "fig18.toml: sensor.noise_std: must be >= 0"),
        ("noise_std = 0.5", "noise_std = nan", "fig18.toml: sensor.noise_std: must be finite"),
        ("noise_std = 0.5", "dropout = 1.5", "fig18.toml: sensor.dropout: must be in [0, 1]"),
        ("radius = 5", "radius = 0", "fig18.toml: robot.radius: must be > 0"),
        ("speed = 3.2", "speed = 9.0", "fig18.toml: robot.speed: must be in (0, max_speed"),
        ("goal = [200.0, 380.0]", "", "fig18.toml: robot.goal: exactly one of goal or script"),
        ("goal = [200.0, 380.0]", "goal = [200.0, 380.0]\nscript = [[0, 3.0, 0.0]]",
         "fig18.toml: robot.goal: exactly one of goal or script"),
        ("goal = [200.0, 380.0]", "script = [[1, 3.0, 0.0]]",
         "fig18.toml: robot.script[0]: the first row must start at sample 0"),
        ("goal = [200.0, 380.0]", "script = [[0, 3.0, 0.0], [0, 1.0, 0.0]]",
         "fig18.toml: robot.script[1]: from_sample must increase"),
        ("goal = [200.0, 380.0]", "script = [[0, 3.0, 45.0]]",
         "fig18.toml: robot.script[0]: |turn| 45 exceeds max_turn_deg 30"),
        ("goal = [200.0, 380.0]", "script = [[0, 3.0]]",
         "fig18.toml: robot.script[0]: expected 3 elements, got 2"),
        ("goal = [200.0, 380.0]", "script = [[0.5, 3.0, 0.0]]",
         "fig18.toml: robot.script[0][0]: expected an integer, got float"),
        ("speed = 4.0\n", "", "fig18.toml: obstacle[2].speed: required with path"),
        ("velocity = [3.0, 0.0]", "velocity = [3.0, 0.0]\nspeed = 1.0",
         "fig18.toml: obstacle[1].speed: only allowed with path"),
        ("velocity = [3.0, 0.0]", "velocity = [3.0, 0.0]\npath = [[0, 0], [1, 1]]\nspeed = 1.0",
         "fig18.toml: obstacle[1].path: at most one of velocity or path"),
        ("path = [[120, 260], [260, 260]]", "path = [[120, 260]]",
         "fig18.toml: obstacle[2].path: needs at least 2 waypoints"),
        ('id = "box-1"\npolygon', 'id = "box-1"\ncircle = [1.0, 2.0, 3.0]\npolygon',
         "fig18.toml: obstacle[0].polygon: exactly one of polygon or circle"),
    ],
)
def test_errors_name_file_key_and_reason(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    assert old in EXAMPLE
    message = error_of(tmp_path, EXAMPLE.replace(old, new, 1))
    assert str(tmp_path / "fig18.toml") in message
    assert expected.removeprefix("fig18.toml: ") in message
    assert message.startswith(str(tmp_path / "fig18.toml") + ": ")


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    message = error_of(tmp_path, EXAMPLE.replace("seed = 7", "seed = = 7"))
    assert message.startswith(f"{tmp_path / 'fig18.toml'}: ")
    assert "line" in message  # tomllib's location survives


def test_missing_file_is_a_scenario_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="nope.toml"):
        load_scenario(tmp_path / "nope.toml")


def test_scenario_error_is_a_value_error() -> None:
    with pytest.raises(ValueError, match=r"^mem: samples: missing required key$"):
        parse_scenario({"name": "x", "robot": {"start": [0, 0, 0], "goal": [1, 1]}}, "mem")


def test_tables_must_be_tables() -> None:
    base = {"name": "x", "samples": 3, "robot": {"start": [0, 0, 0], "goal": [1, 1]}}
    with pytest.raises(ScenarioError, match=r"^m: robot: expected a table, got integer$"):
        parse_scenario({**base, "robot": 3}, "m")
    with pytest.raises(ScenarioError, match=r"^m: obstacle: expected an array, got table$"):
        parse_scenario({**base, "obstacle": {}}, "m")
    with pytest.raises(ScenarioError, match=r"^m: obstacle\[0\]: expected a table"):
        parse_scenario({**base, "obstacle": [1]}, "m")


def test_round_trip_through_toml(tmp_path: Path) -> None:
    original = load_scenario(write(tmp_path, EXAMPLE))
    again = parse_scenario(tomllib.loads(scenario_to_toml(original)), "again")
    assert again == original
    assert again.source == "again"  # source is provenance, not content


def test_round_trip_of_every_feature() -> None:
    scenario = Scenario(
        name="all",
        description='quotes " and \\ and tabs\t and ünïcode and \x7f',
        samples=12,
        seed=99,
        sample_period_s=0.05,
        sensor=SensorSpec(count=181, cone_deg=0.0, fov_deg=180.0, max_range=250.5,
                          noise_std=0.1, dropout=0.25),
        robot=RobotSpec(start=(1.5, -2.25, 45.0), radius=4.0, speed=2.0,
                        script=((0, 2.0, 0.0), (5, -1.0, 12.5)), max_speed=3.0,
                        max_turn_deg=20.0, odom_noise_forward=0.0, odom_noise_turn_deg=0.3),
        obstacles=(
            ObstacleSpec(id="p", polygon=((0.0, 0.0), (1.0, 0.0), (0.1 + 0.2, 1.0))),
            ObstacleSpec(id="c", circle=(3.0, 4.0, 1e-3), velocity=(-0.5, 1.0 / 3.0)),
            ObstacleSpec(id="q", circle=(3.0, 9.0, 2.0), path=((3.0, 9.0), (8.0, 9.0)),
                         speed=0.7),
        ),
    )
    assert parse_scenario(tomllib.loads(scenario_to_toml(scenario))) == scenario


def test_dataclass_checks_apply_without_a_file() -> None:
    with pytest.raises(ValueError, match="^count: must be >= 1"):
        SensorSpec(count=0)
    with pytest.raises(ValueError, match="^radius:"):
        RobotSpec(start=(0.0, 0.0, 0.0), goal=(1.0, 1.0), radius=-1.0)
    with pytest.raises(ValueError, match="^circle: radius must be > 0"):
        ObstacleSpec(id="a", circle=(0.0, 0.0, 0.0))
    assert ObstacleSpec(id="a", circle=(0.0, 0.0, 1.0), velocity=(1.0, 0.0)).moving
    assert not ObstacleSpec(id="a", circle=(0.0, 0.0, 1.0)).moving
    assert math.isclose(SensorSpec().cone_deg, 10.0)
