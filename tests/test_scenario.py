"""Scenario loading: defaults, extends, and one clear line per problem for every kind of bad input."""

import math
import re
import subprocess
import sys

import pytest

from lkbench.scenario import SCENARIO_DIR, ScenarioError, load_scenario, scenario_from_dict, shipped_scenarios

MINIMAL = {"name": "tiny", "road": {"segments": [{"straight": {"length_m": 100}}]}}


def problems_of(path) -> list[str]:
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    return caught.value.problems


def test_minimal_file_gets_every_default(write_yaml):
    scenario = load_scenario(write_yaml("tiny.yaml", MINIMAL))
    assert scenario.road.lanes == 2 and scenario.road.lane_width_m == 4.0
    assert scenario.traffic.vehicles == 0 and scenario.ego.start == "cyclic"
    assert scenario.episode.policy_hz == 10 and scenario.conditions.weather == "clear"
    # The paper's pixel thresholds at 5 m / 235 px.
    assert scenario.reward.d_lane_m == pytest.approx(2.128, abs=1e-3)
    assert scenario.reward.d_clip_m == pytest.approx(1.702, abs=1e-3)
    assert scenario.termination.d_reset_m == pytest.approx(1.809, abs=1e-3)
    assert scenario.to_dict()["road"]["segments"][0]["straight"]["length_m"] == 100


def test_every_shipped_scenario_loads_and_the_required_ones_exist():
    names = set(shipped_scenarios())
    required = {
        "straight-clear",
        "curved-clear",
        "curved-traffic",
        "s-curve-guardrails",
        "dense-traffic",
        "night-rain",
        "fog-worn-markings",
        "paper",
    }
    assert required <= names
    reference = load_scenario("curved-traffic")
    radii = [s.arc.radius_m for s in reference.road.segments if s.arc]
    assert reference.road.lanes == 2 and 6 <= reference.traffic.vehicles <= 10
    assert min(radii) >= 35 and max(radii) <= 80
    assert {s.arc.direction for s in reference.road.segments if s.arc} == {"left", "right"}
    paper = load_scenario(SCENARIO_DIR / "paper.yaml")
    assert paper.road.lane_width_m == 5.0 and paper.road.guardrails and paper.traffic.speed_kmh == (20, 20)


def test_extends_overrides_deeply_and_resolves_relative_paths(write_yaml, tmp_path):
    (tmp_path / "sub").mkdir()
    write_yaml("base.yaml", {**MINIMAL, "name": "base", "traffic": {"vehicles": 3, "behavior": "defensive"}})
    child = write_yaml("sub/child.yaml", {"name": "child", "extends": "../base.yaml", "traffic": {"vehicles": 5}})
    scenario = load_scenario(child)
    assert scenario.name == "child"
    assert scenario.traffic.vehicles == 5 and scenario.traffic.behavior == "defensive"
    assert math.isclose(scenario.road.length_m, 100)


def test_arc_length_and_road_length():
    scenario = load_scenario("loop-360")
    assert scenario.road.length_m == pytest.approx(2 * math.pi * 50)


@pytest.mark.parametrize(
    "content, expected",
    [
        ("", r"tiny\.yaml: the file is empty"),
        ("name: [unclosed", r"tiny\.yaml: YAML syntax error at line 1"),
        ("- 1\n- 2\n", r"tiny\.yaml: the file must be a mapping"),
        ({"road": MINIMAL["road"]}, r"tiny\.yaml: name: required field is missing"),
        ({**MINIMAL, "name": "Bad Name"}, r"name: 'Bad Name' does not match"),
        ({**MINIMAL, "raod": {}}, r"tiny\.yaml: raod: unknown key \(allowed: .*\); did you mean 'road'\?"),
        (
            {"name": "x", "road": {"lanes": 9, "segments": MINIMAL["road"]["segments"]}},
            r"tiny\.yaml: road\.lanes: 9 is out of range \(allowed: <= 6\)",
        ),
        (
            {"name": "x", "road": {"lanes": "two", "segments": MINIMAL["road"]["segments"]}},
            r"road\.lanes: 'two' has the wrong type \(allowed: an integer\)",
        ),
        ({"name": "x", "road": {"segments": []}}, r"road\.segments: needs at least 1 item"),
        (
            {
                "name": "x",
                "road": {
                    "segments": [
                        {"straight": {"length_m": 10}},
                        {"arc": {"radius_m": 50, "angle_deg": 400, "direction": "left"}},
                    ]
                },
            },
            r"road\.segments\[1\]\.arc\.angle_deg: 400 is out of range \(allowed: <= 360\)",
        ),
        (
            {"name": "x", "road": {"segments": [{"arc": {"radius_m": 50, "angle_deg": 90, "direction": "up"}}]}},
            r"road\.segments\[0\]\.arc\.direction: 'up' is not allowed \(allowed: 'left' or 'right'\)",
        ),
        (
            {
                "name": "x",
                "road": {"segments": [{"arc": {"radius_m": 50, "angle_deg": 90, "direction": "left", "radius": 3}}]},
            },
            r"road\.segments\[0\]\.arc\.radius: unknown key \(allowed: radius_m, angle_deg, direction\); "
            r"did you mean 'radius_m'\?",
        ),
        (
            {
                "name": "x",
                "road": {
                    "segments": [
                        {"straight": {"length_m": 10}, "arc": {"radius_m": 50, "angle_deg": 9, "direction": "left"}}
                    ]
                },
            },
            r"road\.segments\[0\]: a segment needs exactly one of 'straight' or 'arc'",
        ),
        (
            {"name": "x", "road": {"segments": [{"arc": {"radius_m": 4, "angle_deg": 90, "direction": "left"}}]}},
            r"road\.segments\[0\]\.arc\.radius_m: 4 is too tight",
        ),
        ({**MINIMAL, "traffic": {"speed_kmh": [30, 10]}}, r"traffic\.speed_kmh: .*min 30 is above max 10"),
        (
            {**MINIMAL, "episode": {"policy_hz": 10, "simulation_hz": 15}},
            r"episode: simulation_hz 15 is not a multiple of policy_hz 10",
        ),
        (
            {**MINIMAL, "conditions": {"marking_wear": 1.5}},
            r"conditions\.marking_wear: 1\.5 is out of range \(allowed: <= 1",
        ),
        ({**MINIMAL, "ego": {"lane": 4}}, r"ego\.lane: 4 does not exist \(allowed: 0\.\.1\)"),
        (
            {**MINIMAL, "camera": {"view": "sideways"}},
            r"camera\.view: 'sideways' is not allowed \(allowed: 'bev' or 'front'\)",
        ),
        ({**MINIMAL, "camera": {"view": "front", "pitch_deg": 70}}, r"camera\.pitch_deg: 70 is out of range"),
        ({**MINIMAL, "extends": 3}, r"extends: 3 has the wrong type"),
        ({**MINIMAL, "extends": "missing.yaml"}, r"extends: 'missing\.yaml' not found"),
    ],
)
def test_bad_input_gives_one_located_line(write_yaml, content, expected):
    path = write_yaml("tiny.yaml", content)
    problems = problems_of(path)
    assert any(re.search(expected, line) for line in problems), problems
    assert all(line.startswith(f"{path}: ") for line in problems)


def test_several_problems_are_all_reported(write_yaml):
    problems = problems_of(write_yaml("tiny.yaml", {**MINIMAL, "traffic": {"vehicles": -1, "behaviour": "idm"}}))
    assert len(problems) == 2
    assert any("traffic.vehicles" in p for p in problems) and any("did you mean 'behavior'" in p for p in problems)


def test_extends_a_shipped_name_from_any_folder_unless_a_file_beside_it_has_it(write_yaml, tmp_path):
    write_yaml("fog.yaml", {"name": "fog", "extends": "curved-traffic", "conditions": {"weather": "fog"}})
    fog, shipped = load_scenario(tmp_path / "fog.yaml"), load_scenario("curved-traffic")
    assert (fog.conditions.weather, shipped.conditions.weather) == ("fog", "clear")
    assert fog.traffic == shipped.traffic and fog.road == shipped.road
    write_yaml("curved-traffic", {**MINIMAL, "name": "local"})  # a file of that name beside it comes first
    assert load_scenario(tmp_path / "fog.yaml").road == scenario_from_dict(MINIMAL).road
    write_yaml("lost.yaml", {**MINIMAL, "name": "lost", "extends": "no-such-scenario"})
    assert problems_of(tmp_path / "lost.yaml") == [
        f"{tmp_path / 'lost.yaml'}: extends: 'no-such-scenario' not found (looked for {tmp_path / 'no-such-scenario'}; "
        "allowed: a file or a shipped name)"
    ]


def test_extends_cycle_and_missing_file(write_yaml, tmp_path):
    write_yaml("a.yaml", {**MINIMAL, "name": "a", "extends": "b.yaml"})
    write_yaml("b.yaml", {**MINIMAL, "name": "b", "extends": "a.yaml"})
    assert any("cycle a.yaml -> b.yaml -> a.yaml" in p for p in problems_of(tmp_path / "a.yaml"))
    assert problems_of(tmp_path / "nope.yaml") == [f"{tmp_path / 'nope.yaml'}: file not found"]


def test_cli_validate_exit_codes_and_no_traceback(write_yaml):
    good = write_yaml("good.yaml", MINIMAL)
    bad = write_yaml("bad.yaml", {**MINIMAL, "road": {"lanes": 0, "segments": []}})

    def run(*files):
        return subprocess.run(
            [sys.executable, "-m", "lkbench.cli", "scenario", "validate", *map(str, files)],
            capture_output=True,
            text=True,
        )

    ok = run(good)
    assert ok.returncode == 0 and "ok" in ok.stdout
    failed = run(good, bad)
    assert failed.returncode == 2
    lines = failed.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith(f"{bad}: road.") for line in lines)
    assert "Traceback" not in failed.stderr
    missing = run(bad.parent / "absent.yaml")
    assert missing.returncode == 2 and "file not found" in missing.stderr and "Traceback" not in missing.stderr
