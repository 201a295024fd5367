"""`pid-sensors`, the classical pipeline on the sensors: it reads the observation alone (any touch of the
simulator fails), its settings hold no road, it keeps a straight lane, brakes for a car ahead in its lane
and not for one beside or the road's edge, its filter and speed model give known answers, and `lkbench`
lists, runs and evaluates it as a method."""

import json
import math

import numpy as np
import pytest

from baselines.classical_sensors import (
    LaneTracker,
    SensorLaneKeeper,
    SensorSpec,
    SpeedModel,
    gap_ahead_m,
    object_returns,
    sensor_lane_keeper,
)
from baselines.registry import METHODS
from lkbench.cli import main
from lkbench.levels import TrialLevels
from lkbench.plan import budget_scenario
from lkbench.protocol import EVAL_SEED_BASE, evaluation_scenario, method_env
from lkbench.scenario import load_scenario, scenario_from_dict
from lkbench.sensors.lane_detector import LaneEstimate
from lkbench.sensors.lidar import LidarScanner, normalise

METHOD = METHODS["pid-sensors"]


def standard(name: str):
    """A shipped scenario as the reference comparison evaluates it: the standard budget's camera, random starts."""
    return evaluation_scenario(budget_scenario(load_scenario(name), "standard"))


class TruthTrap:
    """An environment whose every attribute raises: what the controller may not read."""

    def __getattribute__(self, name):
        raise AssertionError(f"the sensors-only controller read env.{name}")


def drive(scenario, steps: int, seed: int, keeper=None):
    """``steps`` steps of ``keeper`` (default: built for ``scenario``) given a :class:`TruthTrap` as its env;
    the true offsets, the speeds and the keeper."""
    env = method_env(METHOD, scenario)
    keeper = keeper or sensor_lane_keeper(scenario)
    obs, _ = env.reset(seed=seed)
    keeper.reset()
    offsets, speeds, actions = [], [], []
    for _ in range(steps):
        action = keeper(obs, TruthTrap())
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        offsets.append(info["offset_m"])
        speeds.append(env.unwrapped.vehicle.speed)
        if terminated or truncated:
            break
    env.close()
    return np.array(offsets), np.array(speeds), np.array(actions), keeper


def test_it_observes_what_the_learners_observe_and_reads_nothing_of_the_simulator():
    assert METHOD.observation == METHODS["ppo-pid"].observation == ("image", "lidar", "pid")
    assert METHOD.learner is None and METHOD.reference == "sensors" and METHODS["pid"].reference == "oracle"
    offsets, _, _, keeper = drive(standard("curved-traffic"), 150, seed=5)
    assert len(offsets) == 150  # every step read the observation only: a touch of TruthTrap raises
    env_types = ("LaneKeepingEnv", "Road", "RoadNetwork", "Vehicle", "Scenario")
    held = [type(value).__name__ for value in vars(keeper).values()] + [type(v).__name__ for v in vars(keeper.spec)]
    assert not set(held) & set(env_types)


def test_its_settings_hold_no_road_so_another_road_and_traffic_drive_it_the_same():
    reference = load_scenario("curved-traffic")
    data = reference.to_dict()
    data["road"]["segments"] = [{"straight": {"length_m": 300.0}}]
    data["traffic"]["vehicles"] = 2
    elsewhere = scenario_from_dict(data, source="test")
    assert SensorSpec.from_scenario(elsewhere) == SensorSpec.from_scenario(reference)
    # The same observations give the same actions, whichever road the controller was built on.
    _, _, actions, _ = drive(standard("curved-traffic"), 60, seed=2)
    built_elsewhere = sensor_lane_keeper(evaluation_scenario(budget_scenario(elsewhere, "standard")))
    _, _, actions_elsewhere, _ = drive(standard("curved-traffic"), 60, seed=2, keeper=built_elsewhere)
    assert np.array_equal(actions, actions_elsewhere)


def test_it_keeps_a_straight_clear_lane():
    offsets, speeds, _, _ = drive(standard("straight-clear"), 300, seed=3)
    assert len(offsets) == 300 and np.abs(offsets).max() < 0.45  # from a random start within +-0.4 m
    settled = offsets[30:]  # after 3 s
    assert np.abs(settled).max() < 0.06 and np.sqrt(np.mean(settled**2)) < 0.03
    assert speeds[-1] * 3.6 == pytest.approx(20.0, abs=0.5)  # the target speed, nobody ahead


def test_its_speed_model_is_the_cars_speed():
    _, speeds, actions, _ = drive(standard("straight-clear"), 80, seed=1)
    assert len(actions) == 80  # the whole drive, none of it cut short
    model = SpeedModel(SensorSpec.from_scenario(standard("straight-clear")))
    # Its own commands give the car's speeds: the env's servo, integrated as it is.
    keeper_speeds = []
    for action in actions:
        model.step((float(action[1]) + 1.0) / 2.0 * model.spec.max_speed_mps)
        keeper_speeds.append(model.speed_mps)
    assert np.allclose(keeper_speeds, speeds, atol=1e-9)


def lidar_of(spec: SensorSpec, vehicles=(), segments=()) -> np.ndarray:
    """The observation's LiDAR entry (ranges / range) from the front bumper at the origin, heading +x."""
    scanner = LidarScanner(spec.lidar)
    ranges = scanner.scan(np.zeros(2), 0.0, np.asarray(segments, float).reshape(-1, 4), np.asarray(vehicles, float))
    return normalise(ranges, spec.lidar.range_m)


def target_speed_mps(spec: SensorSpec, lidar: np.ndarray) -> float:
    keeper = SensorLaneKeeper(spec)
    image = np.zeros((3, spec.camera.height_px, spec.camera.width_px), np.uint8)  # no paint: hold straight
    action = keeper({"image": image, "lidar": lidar, "pid": np.zeros(1, np.float32)})
    assert action[0] == 0.0
    return (float(action[1]) + 1.0) / 2.0 * spec.max_speed_mps


def car_ahead(gap_m: float, right_m: float = 0.0) -> list[list[float]]:
    """A 5 x 2 m car aligned with the ego, its rear ``gap_m`` ahead of the front bumper, ``right_m`` to the right."""
    return [[gap_m + 2.5, right_m, 0.0, 5.0, 2.0]]


def test_it_brakes_for_a_car_ahead_in_its_lane_and_not_for_one_beside_or_the_road_edge():
    spec = SensorSpec.from_scenario(standard("curved-traffic"))
    start_mps = spec.start_speed_mps
    behind = {gap_m: target_speed_mps(spec, lidar_of(spec, car_ahead(gap_m))) for gap_m in (4.0, 8.0, 30.0)}
    # IDM at 15 km/h behind a car 8 m ahead: the wanted gap is 6 + 4.2 x 1.5 = 12.3 m, so it brakes.
    assert behind[4.0] < behind[8.0] < start_mps - 1.0
    assert behind[30.0] > start_mps  # far: it still closes in
    kerbs = [[-20.0, 3.5, 60.0, 3.5], [-20.0, -4.5, 60.0, -4.5]]
    for clear in (lidar_of(spec), lidar_of(spec, car_ahead(8.0, right_m=4.0)), lidar_of(spec, segments=kerbs)):
        assert target_speed_mps(spec, clear) > start_mps


def test_the_gap_is_the_nearest_object_in_the_lane_and_long_runs_are_the_road_edge():
    spec = SensorSpec.from_scenario(load_scenario("curved-traffic"))
    angles, range_m = LidarScanner(spec.lidar).angles_rad, spec.lidar.range_m
    kerb = [[-10.0, 1.2, 60.0, 1.2]]  # a kerb inside the corridor, all along
    car = [[12.0 + 2.5, 0.0, 0.0, 5.0, 2.0]]
    ranges = lidar_of(spec, car, kerb) * range_m
    objects = object_returns(ranges, angles, range_m)
    assert objects.any() and not objects[angles > 0.3].any()  # the kerb's beams are no object
    straight = (0.0, 0.0, 0.0)
    assert gap_ahead_m(ranges, angles, straight, 2.5, range_m) == pytest.approx(12.0, abs=0.05)
    assert gap_ahead_m(lidar_of(spec, segments=kerb) * range_m, angles, straight, 2.5, range_m) == math.inf
    # On a left curve the lane bends away from a car straight ahead 25 m off: not in the lane.
    far = lidar_of(spec, [[25.0 + 2.5, 0.0, 0.0, 5.0, 2.0]]) * range_m
    assert gap_ahead_m(far, angles, straight, 2.5, range_m) == pytest.approx(25.0, abs=0.05)
    assert gap_ahead_m(far, angles, (0.0, 0.0, -1.0 / 30.0), 2.5, range_m) == math.inf


def frame(offset_m: float, heading_rad: float, curvature_1pm: float | None = None) -> LaneEstimate:
    return LaneEstimate(offset_m, True, 10.0, 20.0, heading_rad, curvature_1pm)


def test_the_tracker_moves_with_the_bicycle_and_rejects_a_frame_that_contradicts_it():
    tracker = LaneTracker(length_m=5.0)
    assert not tracker.correct(frame(0.1, 0.0, 0.0)) and not tracker.known  # one frame may be another lane's
    assert tracker.correct(frame(0.1, 0.0, 0.0)) and tracker.known  # two that agree start the estimate
    assert (tracker.offset_m, tracker.heading_error_rad, tracker.curvature_1pm) == (0.1, 0.0, 0.0)
    steering_rad, speed_mps, dt_s = 0.2, 5.0, 0.1
    tracker.predict(steering_rad, [speed_mps], dt_s)
    beta = math.atan(math.tan(steering_rad) / 2)
    assert tracker.offset_m == pytest.approx(0.1 + speed_mps * math.sin(beta) * dt_s)
    assert tracker.heading_error_rad == pytest.approx(speed_mps * math.sin(beta) / 2.5 * dt_s)
    before = tracker.state.copy()
    assert not tracker.correct(frame(1.8, -0.3))  # another lane's paint
    assert np.array_equal(tracker.state, before) and tracker.rejected == 1
    assert not tracker.correct(LaneEstimate(math.nan, False, None, None))  # nothing seen: the prediction stays
    assert tracker.correct(frame(before[0] + 0.02, before[1]))
    assert before[0] < tracker.offset_m < before[0] + 0.02 and tracker.rejected == 0
    tracker.reset()
    assert not tracker.known


def test_a_first_frame_from_another_lane_does_not_start_the_estimate_and_agreeing_rejections_replace_it():
    tracker = LaneTracker(length_m=5.0)
    for outlier_first in (frame(1.9, 0.4), frame(-0.2, 0.01), frame(-0.21, 0.012)):
        tracker.correct(outlier_first)
    assert tracker.known and tracker.offset_m == pytest.approx(-0.21) and tracker.heading_error_rad == 0.012
    for _ in range(10):  # the estimate starts wide; frames that agree with it make it sure
        assert tracker.correct(frame(-0.21, 0.012))
    # Frames that contradict the estimate but agree with each other: after three, they are believed.
    for taken in (False, False, True):
        assert tracker.correct(frame(1.0, 0.1)) is taken
    assert tracker.known and tracker.offset_m == 1.0 and tracker.rejected == 0
    for _ in range(10):
        assert tracker.correct(frame(1.0, 0.1))
    # Rejected frames that disagree with each other replace nothing.
    for offset_m in (-1.5, 2.5, -1.5, 2.5):
        assert not tracker.correct(frame(offset_m, 0.3 * np.sign(offset_m)))
    assert tracker.offset_m == pytest.approx(1.0) and tracker.rejected == 4


def test_methods_lists_it_as_the_sensors_reference(capsys):
    assert main(["methods"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert "sensors reference" in lines["pid-sensors"] and "oracle reference" in lines["pid"]


def test_lkbench_runs_and_evaluates_it_under_the_protocol(tmp_path):
    out = tmp_path / "run"
    code = main(
        ["run", "--method", "pid-sensors", "--scenario", "straight-clear", "--budget", "quick", "--trials", "2"]
        + ["--seed", "0", "--out", str(out), "--json"]
    )
    assert code == 0
    result = json.loads((out / "eval.json").read_text())
    assert result["method"] == "pid-sensors" and result["trials"] == 2 and result["steps_trained"] == 0
    assert result["rmse_m"] < 0.06 and result["failure_rate"] == 0.0


def test_on_a_family_each_level_is_driven_by_a_controller_built_for_that_level():
    # The family's own lane width (4.0 m) is no level's: the detector would assume the wrong width.
    family = evaluation_scenario(budget_scenario(load_scenario("procedural-family"), "standard"))
    assert isinstance(METHOD.build_controller(standard("curved-traffic")), SensorLaneKeeper)
    act = METHOD.build_controller(family)
    env = method_env(METHOD, family, levels=TrialLevels(EVAL_SEED_BASE))
    widths = []
    for trial in (0, 1):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + trial)
        act.reset()
        act(obs, env)
        widths.append(act.level_controller.spec.lane_width_m)
        assert widths[-1] == env.unwrapped.scenario.road.lane_width_m != family.road.lane_width_m
    env.close()
    assert widths[0] != widths[1]
