"""Scenario families: levels as pure functions of their seed, the training and test split, hold-outs, and
an environment whose resets rebuild road, traffic and conditions."""

import json
import math

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lkbench.cli import main
from lkbench.env import LaneKeepingEnv
from lkbench.errors import InputError
from lkbench.levels import (
    TEST_LEVELS,
    TRAINING_LEVEL_BASE,
    TrainingLevels,
    TrialLevels,
    held_out,
    level_conditions,
    level_scenario,
)
from lkbench.scenario import ScenarioError, load_scenario, scenario_from_dict

PROCEDURAL = load_scenario("procedural-family")
CONDITIONS = load_scenario("curved-family")


def _family(**family) -> dict:
    data = load_scenario("curved-traffic").to_dict()
    return {**data, "name": "fam", "family": family}


def test_a_level_is_a_pure_function_of_its_seed():
    assert level_scenario(PROCEDURAL, 7) == level_scenario(PROCEDURAL, 7)
    assert level_scenario(PROCEDURAL, 7).name == "procedural-family-level-7"
    assert level_scenario(PROCEDURAL, 7).family is None  # it drives as a plain scenario
    roads = {tuple(map(str, level_scenario(PROCEDURAL, k).road.segments)) for k in range(20)}
    assert len(roads) == 20


def test_varying_one_more_field_leaves_the_others_of_a_level_as_they_were():
    few = scenario_from_dict(_family(lighting=["day", "night"], weather=["clear", "fog"]))
    more = scenario_from_dict(_family(lighting=["day", "night"], weather=["clear", "fog"], vehicles=[0, 6]))
    for level in range(30):
        assert level_conditions(few, level) == level_conditions(more, level)
        assert level_scenario(few, level).road == level_scenario(more, level).road
    assert {level_scenario(more, k).traffic.vehicles for k in range(30)} == set(range(7))


def test_the_unvaried_fields_are_the_scenarios_own():
    level = level_scenario(CONDITIONS, 3)
    reference = load_scenario("curved-traffic")
    assert level.road == reference.road and level.camera == reference.camera and level.reward == reference.reward
    assert {level_scenario(CONDITIONS, k).conditions.lighting for k in range(40)} == {"day", "dusk", "night"}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(level=st.integers(0, 2**31 - 1))
def test_every_level_of_the_shipped_procedural_family_is_a_valid_road_within_its_bounds(level):
    concrete = level_scenario(PROCEDURAL, level)  # validated as any scenario is, capacity included
    bounds = PROCEDURAL.family.road
    assert bounds.length_m[0] - 1e-6 <= concrete.road.length_m <= bounds.length_m[1] + 1e-6
    heading_deg = 0.0
    for segment in concrete.road.segments:
        if segment.arc is not None:
            assert bounds.arc_radius_m[0] <= segment.arc.radius_m <= bounds.arc_radius_m[1]
            heading_deg += segment.arc.angle_deg * (1 if segment.arc.direction == "left" else -1)
            # The last piece may take a few metres more than its bound to reach the level's length.
            assert abs(heading_deg) <= bounds.max_heading_deg + math.degrees(5.0 / segment.arc.radius_m) + 1e-6
        assert segment.length_m > 0
    assert 1 <= concrete.road.lanes <= 3 and 0 <= concrete.traffic.vehicles <= 12


def test_training_and_test_levels_are_disjoint_and_hold_outs_stay_out_of_training():
    ten = TrainingLevels(PROCEDURAL, 10)
    assert ten.seeds[0] >= TRAINING_LEVEL_BASE and len(ten.seeds) == 10 == len(set(ten.seeds))
    assert not any(held_out(PROCEDURAL, level) for level in ten.seeds)
    skipped = [k for k in range(TRAINING_LEVEL_BASE, ten.seeds[-1]) if k not in ten.seeds]
    assert skipped and all(held_out(PROCEDURAL, k) for k in skipped)  # exactly the held-out ones are skipped
    unlimited = TrainingLevels(PROCEDURAL)
    rng = np.random.default_rng(0)
    drawn = [unlimited.draw(rng) for _ in range(300)]
    assert min(drawn) >= TRAINING_LEVEL_BASE > TEST_LEVELS - 1
    assert not any(held_out(PROCEDURAL, level) for level in drawn)
    conditions = [level_conditions(PROCEDURAL, level) for level in range(200)]
    held = [c for c in conditions if c.weather == "fog" and c.marking_wear >= 0.5]
    assert held  # the test levels keep the held-out combination
    assert any(c.weather == "fog" for c in map(lambda k: level_conditions(PROCEDURAL, k), drawn))
    assert any(c.marking_wear >= 0.5 for c in map(lambda k: level_conditions(PROCEDURAL, k), drawn))


@pytest.mark.parametrize(
    "family, needle",
    [
        ({"lanes": [3, 1]}, "family.lanes: min 3 is above max 1"),
        ({"lanes": [1, 7]}, "family.lanes: [1, 7] out of range (allowed: 1 <= min <= max <= 6)"),
        ({"marking_wear": [0.2, 1.5]}, "family.marking_wear: [0.2, 1.5] out of range"),
        ({"lighting": []}, "family.lighting"),
        # The reference road's tightest arc has a 35 m radius: 6 lanes of 6 m reach 19.5 m from its centre line.
        ({"lanes": [1, 6], "lane_width_m": [5.0, 6.0]}, None),
        # 3 lanes of 4 m and 1.5 m shoulders reach 7.5 m, and an arc needs 1 m more.
        ({"road": {"arc_radius_m": [8.5, 50]}, "lanes": [2, 3]}, "family.road.arc_radius_m: min 8.5 is too tight"),
        ({"road": {"arc_radius_m": [8.6, 50]}, "lanes": [2, 3]}, None),
        ({"vehicles": [0, 50]}, "family.vehicles: 50 vehicles do not always fit on the shortest level's road"),
        ({"hold_out": [{}]}, "family.hold_out[0]: an empty combination holds out every level"),
        ({"road": {"length_m": [2000, 3000], "straight_length_m": [5, 10]}}, "than 200 segments"),
        ({"weather": ["snow"]}, "family.weather[0]"),
    ],
)
def test_validate_refuses_a_family_one_of_whose_levels_would_be_refused(tmp_path, capsys, family, needle):
    path = tmp_path / "fam.yaml"
    path.write_text(yaml.safe_dump(_family(**family)))
    if needle is None:  # just inside the bounds: accepted, and its levels are valid scenarios
        assert main(["scenario", "validate", str(path)]) == 0
        for level in range(20):
            level_scenario(load_scenario(path), level)
        return
    assert main(["scenario", "validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_hold_outs_that_leave_no_training_level_are_refused():
    everything_fogged = scenario_from_dict(_family(weather=["fog"], hold_out=[{"weather": ["fog"]}]))
    with pytest.raises(InputError, match="keeps nearly every level out of training"):
        TrainingLevels(everything_fogged, 3)


def test_an_environment_on_a_family_rebuilds_its_level_at_each_reset():
    env = LaneKeepingEnv(PROCEDURAL, levels=TrainingLevels(PROCEDURAL, 4))
    space = env.observation_space
    seen = set()
    env.reset(seed=0)
    for _ in range(12):
        obs, info = env.reset()
        seen.add(env.level)
        assert env.scenario == level_scenario(PROCEDURAL, env.level) and info["level"] == env.level
        assert space.contains(obs)
    assert seen == set(TrainingLevels(PROCEDURAL, 4).seeds)
    obs, _ = env.reset(options={"level": 5})
    assert env.level == 5 and env.scenario.name == "procedural-family-level-5"
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["level"] == 5
    tested = LaneKeepingEnv(PROCEDURAL, levels=TrialLevels(seed_base=1000))
    tested.reset(seed=1003)
    assert tested.level == 3
    with pytest.raises(InputError, match="not a trial's"):
        tested.reset(seed=999)
    with pytest.raises(InputError, match="not a scenario family"):
        LaneKeepingEnv("curved-traffic", levels=TrialLevels(0))


def test_levels_print_as_plain_scenarios_that_drive_as_the_level_does(tmp_path, capsys):
    assert main(["scenario", "levels", "procedural-family", "0,100000"]) == 0
    out = capsys.readouterr().out
    documents = list(yaml.safe_load_all(out))
    assert "# level 0: a test level" in out and "# level 100000: a training level" in out
    assert scenario_from_dict(documents[0]) == level_scenario(PROCEDURAL, 0).model_copy(update={"source": "<dict>"})
    path = tmp_path / "level-0.yaml"
    path.write_text(yaml.safe_dump(documents[0]))
    assert main(["drive", "--scenario", str(path), "--episodes", "1", "--seed", "5", "--json"]) == 0
    plain = capsys.readouterr().out
    # Episode i of a drive on a family is test level i, reset with the drive's seed + i as any drive.
    assert main(["drive", "--scenario", "procedural-family", "--episodes", "1", "--seed", "5", "--json"]) == 0
    family, alone = json.loads(capsys.readouterr().out), json.loads(plain)
    # NRMSE aside: on a family it is over the family's own lane width (the level's is drawn).
    assert family.pop("nrmse") != alone.pop("nrmse")
    assert family.keys() == alone.keys()
    assert all(family[k] == alone[k] or (math.isnan(family[k]) and math.isnan(alone[k])) for k in family)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["scenario", "preview", "curved-traffic", "--level", "3", "-o", "{tmp}/p.png"],
            "--level: curved-traffic is not",
        ),
        (
            ["scenario", "preview", "procedural-family", "--level", "-1", "-o", "{tmp}/p.png"],
            "--level: -1 (allowed: 0..",
        ),
        (["scenario", "levels", "curved-traffic", "1"], "not a scenario family"),
        (["scenario", "levels", "procedural-family", "x"], "LEVELS: 'x' is not a comma-separated list of integers"),
        (["run", "--method", "pid", "--train-levels", "5"], "--train-levels: curved-traffic is not a scenario family"),
        (["run", "--method", "pid", "--scenario", "procedural-family", "--train-levels", "0"], "--train-levels: 0"),
    ],
)
def test_bad_level_options_are_one_line(tmp_path, capsys, argv, needle):
    assert main([part.format(tmp=tmp_path) for part in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_a_run_on_a_family_trains_on_its_training_levels_and_is_evaluated_on_test_levels(tmp_path):
    import pandas as pd

    from lkbench.plan import plan_run
    from lkbench.runner import execute_run

    plan = plan_run(
        "ppo",
        PROCEDURAL,
        steps=64,
        seed=0,
        eval_trials=2,
        device="cpu",
        overrides=["n_steps=32", "batch_size=32", "n_epochs=1", "scenario.episode.duration_s=3"],
        train_levels=3,
    )
    execute_run(plan, tmp_path / "run", show_progress=False)
    config = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert config["train_levels"] == 3 and config["scenario"]["family"]["lanes"] == [1, 3]
    steps = pd.read_parquet(tmp_path / "run" / "eval_steps.parquet")
    assert sorted(steps["trial"].unique()) == [0, 1]
    pid = tmp_path / "pid"
    execute_run(plan_run("pid", PROCEDURAL, seed=0, eval_trials=2), pid, show_progress=False)
    # Trial i of the protocol on a family is test level i: the pid drive of level 1 as a plain scenario.
    from baselines.classical import LaneKeepingAssistant
    from lkbench.evaluation import run_episodes
    from lkbench.protocol import EVAL_SEED_BASE, evaluation_scenario

    plain = LaneKeepingEnv(evaluation_scenario(level_scenario(PROCEDURAL, 1)))
    alone = run_episodes(plain, LaneKeepingAssistant(), 1, EVAL_SEED_BASE + 1)
    logged = pd.read_parquet(pid / "eval_steps.parquet")
    assert np.allclose(logged[logged["trial"] == 1]["offset_m"].to_numpy(), alone.steps["offset_m"].to_numpy())
    # The episode log says which level each trial drove, and in what.
    episodes = pd.read_parquet(pid / "eval_episodes.parquet")
    assert episodes["level"].tolist() == [0, 1]
    for level in (0, 1):
        row, concrete = episodes.iloc[level], level_scenario(PROCEDURAL, level)
        assert (row["lighting"], row["weather"]) == (concrete.conditions.lighting, concrete.conditions.weather)
        assert row["marking_wear"] == concrete.conditions.marking_wear
        assert row["lane_width_m"] == concrete.road.lane_width_m
        assert 0 <= row["start_lane"] < concrete.road.lanes
    assert alone.episodes["level"].tolist() == [-1]


def test_a_family_without_levels_is_refused_where_levels_are_asked_for():
    with pytest.raises(InputError, match="not a scenario family"):
        level_scenario(load_scenario("curved-traffic"), 0)
    with pytest.raises(ScenarioError, match="family.vehicles"):
        scenario_from_dict(_family(vehicles=[0, 60]))


def test_an_evaluation_on_the_training_levels_drives_them_beside_the_test_levels(tmp_path, capsys):
    import pandas as pd

    from baselines.classical import LaneKeepingAssistant
    from lkbench.evaluation import run_episodes
    from lkbench.plan import plan_run
    from lkbench.protocol import EVAL_SEED_BASE, evaluation_scenario
    from lkbench.runner import execute_run

    run = tmp_path / "pid"
    short = ["scenario.episode.duration_s=3"]
    execute_run(plan_run("pid", PROCEDURAL, seed=0, eval_trials=2, overrides=short, train_levels=2), run, False)
    assert main(["eval", str(run), "--levels", "training", "--trials", "3"]) == 0
    assert f"wrote {run / 'eval-procedural-family-training-levels.json'}" in capsys.readouterr().out
    result = json.loads((run / "eval-procedural-family-training-levels.json").read_text())
    assert result["scenario"] == "procedural-family (training levels)" and result["levels"] == "training"
    assert json.loads((run / "eval.json").read_text())["levels"] == "test"
    # Trial 2 of 3 on two training levels is the first one again: the pid drive of that level alone.
    first = TrainingLevels(PROCEDURAL, 2).seeds[0]
    shorter = PROCEDURAL.model_copy(update={"episode": PROCEDURAL.episode.model_copy(update={"duration_s": 3.0})})
    alone = run_episodes(
        LaneKeepingEnv(evaluation_scenario(level_scenario(shorter, first))),
        LaneKeepingAssistant(),
        1,
        EVAL_SEED_BASE + 2,
    )
    logged = pd.read_parquet(run / "eval_steps-procedural-family-training-levels.parquet")
    assert np.allclose(logged[logged["trial"] == 2]["offset_m"].to_numpy(), alone.steps["offset_m"].to_numpy())
    assert main(["eval", str(run), "--levels", "training", "--scenario", "night-rain"]) == 2
    assert "--levels training:" in capsys.readouterr().err


def test_a_sweep_runs_each_count_of_training_levels_and_compare_keeps_them_apart(tmp_path, capsys):
    from lkbench.compare import compare
    from lkbench.sweep import SweepError, plan_tasks, run_sweep, sweep_from_dict

    fields = {
        "methods": ["pid"],
        "scenarios": ["procedural-family"],
        "seeds": [0],
        "trials": 2,
        "train_levels": [1, None],
        "eval_training_levels": True,
        "set": ["scenario.episode.duration_s=2"],
        "out": str(tmp_path / "sweep"),
        "compare": False,
    }
    spec = sweep_from_dict(fields, "test")
    names = [task.name for task in plan_tasks(spec)]
    assert names == ["procedural-family__pid__seed0__levels1", "procedural-family__pid__seed0"]
    assert {o.state for o in run_sweep(spec, show=False)} == {"done"}
    for name in names:
        assert (tmp_path / "sweep" / name / "eval-procedural-family-training-levels.json").is_file()
    report = compare([tmp_path / "sweep"], tmp_path / "cmp")
    shown = {(a.group.method, a.group.scenario) for a in report.aggregates}
    assert ("pid (1 training level)", "procedural-family (training levels)") in shown
    assert ("pid", "procedural-family") in shown and report.left_out == []
    with pytest.raises(SweepError, match="--train-levels: curved-traffic is not a scenario family"):
        run_sweep(sweep_from_dict({**fields, "scenarios": ["curved-traffic"]}, "test"), show=False)
