"""Scenario files: the shipped paper map point for point, and every bad-input case."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from helpers import paper_data
from lyapunav import Scenario, ScenarioError, simulate
from lyapunav.policies import SteerToTarget


def _paper_points() -> set[tuple[float, float]]:
    """SPEC.md, Decision (default map), written out independently of the scenario code."""
    points = set()
    for i in range(29):  # every 0.5 m over 0..14
        points.add((i * 0.5, 0.0))
        points.add((0.0, i * 0.5))
    for i in range(21):  # 0..10
        points.add((i * 0.5, 14.0))
        points.add((14.0, i * 0.5))
    for cx, cy in ((5, 5), (9, 7), (4, 10)):
        for dx in (-0.5, 0.0, 0.5):
            for dy in (-0.5, 0.0, 0.5):
                points.add((cx + dx, cy + dy))
    return points


def test_paper_scenario_is_the_default_map_point_for_point(paper):
    got = {(float(x), float(y)) for x, y in np.round(paper.obstacles, 9)}
    assert got == _paper_points()
    assert len(paper.obstacles) == len(got) == 124
    assert paper.obstacles.shape == (124, 2)


def test_paper_scenario_constants(paper):
    assert paper.target == (12.0, 12.0, 0.0)
    assert paper.area == (0.0, 14.0, 0.0, 14.0)
    assert (paper.speed, paper.dt, paper.alpha_3) == (10.0, 0.01, 0.1)
    assert (paper.lambda_1, paper.lambda_2, paper.max_reward) == (5.0, 0.15, 100.0)
    assert paper.collision_distance == 0.5 and paper.goal_radius == 0.5
    assert paper.start.kind == "integer"
    assert paper.start.theta == [0.0, 2 * math.pi]


def test_exit_is_open_at_the_top_right_corner(paper):
    near_exit = paper.obstacles[(paper.obstacles[:, 0] > 10) & (paper.obstacles[:, 1] > 10)]
    assert len(near_exit) == 0


def test_free_start_cells_exclude_obstacles_and_boundary(paper):
    cells = {tuple(c) for c in paper.free_start_cells()}
    # 0..10 integers: x = 0 or y = 0 lie on the boundary; (5,5), (9,7), (4,10) are block centres.
    expected = {(float(x), float(y)) for x in range(1, 11) for y in range(1, 11)}
    expected -= {(5.0, 5.0), (9.0, 7.0), (4.0, 10.0)}
    assert cells == expected


def test_round_trip_through_dict(paper):
    again = Scenario.from_dict(paper.to_dict())
    np.testing.assert_array_equal(again.obstacles, paper.obstacles)
    assert again.to_dict() == paper.to_dict()


def test_from_toml_reads_a_user_file(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(
        """
name = "tiny"
collision_distance = 0.5
goal_radius = 0.5
[area]
x = [0, 4]
y = [0, 4]
[target]
x = 3
y = 3
[vehicle]
speed = 10
dt = 0.01
alpha_3 = 0.1
[reward]
lambda_1 = 5
lambda_2 = 0.15
max_reward = 100
[obstacles]
points = [[1.0, 3.0]]
[[obstacles.segment]]
start = [0, 0]
end = [2, 0]
spacing = 1
[[obstacles.rectangle]]
min = [2, 1]
max = [3, 1.5]
spacing = 0.5
[start]
kind = "uniform"
x = [0, 2]
y = [0, 2]
"""
    )
    scenario = Scenario.from_toml(path)
    expected = [[1, 3], [0, 0], [1, 0], [2, 0], [2, 1], [2, 1.5], [2.5, 1], [2.5, 1.5], [3, 1]]
    expected += [[3, 1.5]]
    np.testing.assert_allclose(scenario.obstacles, expected)
    assert scenario.target == (3.0, 3.0, 0.0)
    assert scenario.start.kind == "uniform"


def test_resolve_accepts_name_path_and_instance(paper, tmp_path):
    assert Scenario.resolve(None) is paper
    assert Scenario.resolve("paper") is paper
    assert Scenario.resolve(paper) is paper


def test_a_folder_named_as_a_shipped_scenario_does_not_hide_it(paper, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()  # e.g. lyapunav train --out paper
    assert Scenario.resolve("paper") is paper


# --- bad input: each case names the file, the key and the problem -----------------------------


def _write(tmp_path, text: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _toml(data: dict) -> str:
    """A minimal TOML writer for the scenario structure (tables, arrays of tables, values)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []
    for key, v in data.items():
        if isinstance(v, dict):
            tables.append((key, v))
        else:
            lines.append(f"{key} = {value(v)}")
    for name, table in tables:
        lines.append(f"[{name}]")
        arrays = []
        for key, v in table.items():
            if isinstance(v, list) and v and isinstance(v[0], dict):
                arrays.append((key, v))
            else:
                lines.append(f"{key} = {value(v)}")
        for key, items in arrays:
            for item in items:
                lines.append(f"[[{name}.{key}]]")
                lines.extend(f"{k} = {value(x)}" for k, x in item.items())
    return "\n".join(lines) + "\n"


def _variant(tmp_path, change) -> str:
    data = paper_data()
    change(data)
    return _write(tmp_path, _toml(data))


def _error(path) -> str:
    with pytest.raises(ScenarioError) as info:
        Scenario.from_toml(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    return message


def test_toml_writer_round_trips_the_paper(tmp_path):
    path = _variant(tmp_path, lambda d: None)
    assert Scenario.from_toml(path).to_dict() == Scenario.paper().to_dict()


def test_not_toml(tmp_path):
    assert "not valid TOML" in _error(_write(tmp_path, "name = [unclosed\n"))


def test_unreadable_file(tmp_path):
    assert "cannot read" in _error(tmp_path / "missing.toml")


def test_unknown_key(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["vehicle"].update(wheels=4)))
    assert "vehicle.wheels" in message and "unknown key" in message


def test_missing_key(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["reward"].pop("lambda_1")))
    assert "reward.lambda_1" in message and "missing" in message


@pytest.mark.parametrize("bad", [math.inf, math.nan])
def test_non_finite_value(tmp_path, bad):
    message = _error(_variant(tmp_path, lambda d: d["vehicle"].update(alpha_3=bad)))
    assert "vehicle.alpha_3" in message and "finite" in message


def test_non_numeric_value(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["vehicle"].update(speed="fast")))
    assert "vehicle.speed" in message and "number" in message


def test_target_outside_area(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["target"].update(x=15.0)))
    assert "'target'" in message and "outside the area" in message


def test_target_inside_collision_distance(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["target"].update(x=9.2, y=7.1)))
    assert "'target'" in message and "collision distance" in message


def test_start_region_outside_area(tmp_path):
    message = _error(_variant(tmp_path, lambda d: d["start"].update(y=[-1.0, 10.0])))
    assert "start.y" in message and "leaves the area" in message


@pytest.mark.parametrize(
    ("table", "key", "where"),
    [
        ("vehicle", "speed", "vehicle.speed"),
        ("vehicle", "dt", "vehicle.dt"),
        (None, "collision_distance", "collision_distance"),
    ],
)
@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_non_positive_constants(tmp_path, table, key, where, bad):
    def change(d):
        (d[table] if table else d)[key] = bad

    message = _error(_variant(tmp_path, change))
    assert f"'{where}'" in message and "greater than 0" in message


def test_non_positive_spacing(tmp_path):
    def change(d):
        d["obstacles"]["segment"][0]["spacing"] = 0.0

    message = _error(_variant(tmp_path, change))
    assert "obstacles.segment[0].spacing" in message and "greater than 0" in message


def test_no_free_start(tmp_path):
    def change(d):
        d["start"].update(x=[5.0, 5.0], y=[5.0, 5.0])

    message = _error(_variant(tmp_path, change))
    assert "'start'" in message and "no free start" in message


def test_no_free_uniform_start(tmp_path):
    def change(d):
        d["start"].update(kind="uniform", x=[4.8, 5.2], y=[4.8, 5.2])

    assert "no free start" in _error(_variant(tmp_path, change))


def _set(path: str, value):
    """A change of the paper's data at a dotted path (``obstacles.segment.0.spacing``)."""

    def change(data):
        *parents, last = path.split(".")
        node = data
        for part in parents:
            node = node[int(part)] if part.isdigit() else node[part]
        node[last] = value

    return change


@pytest.mark.parametrize(
    ("path", "value", "key", "problem"),
    [
        ("reward.lambda_1", 1e39, "reward.lambda_1", "finite in float32"),
        ("reward.max_reward", 1e39, "reward.max_reward", "finite in float32"),
        ("vehicle.speed", 1e39, "vehicle.speed", "finite in float32"),
        ("area.x", [0.0, 1e39], "area.x[1]", "finite in float32"),
        ("target.theta", -1e39, "target.theta", "finite in float32"),
        ("goal_radius", 1e-45, "goal_radius", "zero in float32"),
        ("vehicle.dt", 1e-300, "vehicle.dt", "zero in float32"),
        ("goal_radius", 1e-30, "goal_radius", "not resolvable by float32"),
        ("collision_distance", 1e-9, "collision_distance", "not resolvable by float32"),
        ("vehicle.dt", 1e-10, "vehicle", "not resolvable by float32"),
        ("vehicle.speed", 1e38, "vehicle", "crosses the whole area"),
        ("reward.lambda_1", 1e30, "reward", "beyond float32"),
        ("reward.lambda_2", 1e37, "reward", "beyond float32"),
        ("obstacles.segment.0.spacing", 1e-9, "obstacles", "1.4e+10 obstacle points"),
        ("obstacles.rectangle.0.spacing", 1e-3, "obstacles", "more than 100,000"),
    ],
)
def test_values_float32_cannot_hold_or_without_physical_sense(tmp_path, path, value, key, problem):
    message = _error(_variant(tmp_path, _set(path, value)))
    assert f"key '{key}'" in message and problem in message


def test_too_many_integer_start_cells_refused_before_making_them(tmp_path):
    def change(data):
        data["area"].update(x=[0.0, 1e7], y=[0.0, 1e7])
        data["start"].update(x=[0.0, 1e7], y=[0.0, 1e7])

    message = _error(_variant(tmp_path, change))
    assert "key 'start'" in message and "1e+14 integer start cells" in message


def test_large_maps_load_and_classify_exactly(tmp_path):
    """Many obstacle points load (the free test uses a k-d tree), and a start exactly at the
    collision distance is still free."""

    def change(data):
        data["obstacles"]["points"] = [[1.0 + 0.001 * i, 13.0] for i in range(2000)]

    scenario = Scenario.from_toml(_variant(tmp_path, change))
    assert len(scenario.obstacles) > 2000
    assert scenario.is_free(np.array([[8.1, 6.2], [8.1, 6.3]])).tolist() == [True, False]


def test_training_starts_at_exactly_the_collision_distance_are_free():
    """SPEC.md: a start exactly at the collision distance is feasible, for training starts too.
    Integer starts 3-4-5 away from obstacle points (offsets 0.3 and 0.4 m, exactly 0.5 m in
    exact arithmetic, not in float32 or float64), and one a micrometre closer."""
    data = paper_data()
    data["obstacles"] = {
        "points": [[3.3, 3.4], [6.6, 8.7], [10.0 - 0.4, 5.0 - 0.3], [12.0, 2.0 - 0.499999]],
        "segment": [],
        "rectangle": [],
    }
    scenario = Scenario.from_dict(data, source="3-4-5")
    free = {tuple(cell) for cell in scenario.free_start_cells().tolist()}
    assert {(3.0, 3.0), (7.0, 9.0), (10.0, 5.0)} <= free  # (6.6, 8.7) is 0.5 from (7, 9)
    assert (12.0, 2.0) not in free  # 0.499999 m: in collision

    def exact_free(x: float, y: float) -> bool:
        gaps = [
            (Fraction(str(x)) - Fraction(str(px))) ** 2
            + (Fraction(str(y)) - Fraction(str(py))) ** 2
            for px, py in data["obstacles"]["points"]
        ]
        return min(gaps) >= Fraction(1, 4)

    lo, hi = data["start"]["x"]
    cells = [
        (float(x), float(y))
        for x in range(int(lo), int(hi) + 1)
        for y in range(int(lo), int(hi) + 1)
    ]
    assert free == {cell for cell in cells if exact_free(*cell)}


def test_a_second_map_ships_beside_the_papers():
    """``detour``: the target in the top-left corner and a wall at y = 7 to go around; steering
    straight at the target from below the wall collides with it, from above it arrives."""
    detour = Scenario.resolve("detour")
    assert detour == Scenario.shipped("detour") and detour.name == "detour"
    assert detour.target == (2.0, 12.0, 0.0) and detour.area == Scenario.paper().area
    points = np.asarray(detour.obstacles)
    wall = points[(points[:, 1] == 7.0) & (points[:, 0] >= 3.0)]
    assert len(wall) == 23 and wall[:, 0].min() == 3.0 and wall[:, 0].max() == 14.0
    # the free integer starts, counted again with exact squared distances (the points are halves)
    free = 0
    for x in range(11):
        for y in range(11):
            clear = all(
                (Fraction(x) - Fraction(px)) ** 2 + (Fraction(y) - Fraction(py)) ** 2
                >= Fraction(1, 4)
                for px, py in points.tolist()
            )
            free += clear
    assert len(detour.free_start_cells()) == free == 90
    starts = np.array([[10.0, 3.0, 0.0], [6.0, 9.0, 0.0]])
    paths = simulate(SteerToTarget(detour), starts, 300, detour)
    assert list(paths.outcome) == ["collision", "goal"]
    with pytest.raises(ScenarioError, match="no shipped scenario 'nope'; shipped: paper, detour"):
        Scenario.shipped("nope")
