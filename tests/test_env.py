"""The environment: checkers, spaces, action mapping, termination rules, reproducibility, sensors."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from highway_env.vehicle.behavior import IDMVehicle
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from lkbench import road as roads
from lkbench.env import END_REASONS, ENV_ID, LEADER_RANGE_M, LaneKeepingEnv
from lkbench.scenario import scenario_from_dict, shipped_scenarios
from lkbench.sensors.suite import ImageSensor, LidarSensor

STRAIGHT = {"name": "s", "road": {"segments": [{"straight": {"length_m": 300}}]}}
INFO_KEYS = {
    "offset_m",
    "speed_kmh",
    "steering_rad",
    "lidar_min_m",
    "estimated_offset_m",
    "lane_found",
    "end_reason",
    "rewards",
    "completion",
    "crashed",
    "leader_gap_m",
    "leader_speed_mps",
}


def make(overrides=None, **kwargs) -> LaneKeepingEnv:
    data = {**STRAIGHT, **(overrides or {})}
    return LaneKeepingEnv(scenario_from_dict(data), **kwargs)


def drive(env, action, steps):
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated or truncated:
            break
    return obs, reward, terminated, truncated, info


def test_gymnasium_and_sb3_checkers_pass():
    env = LaneKeepingEnv("curved-traffic")
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(LaneKeepingEnv("curved-traffic"), warn=True)


def test_registered_id_takes_a_scenario_argument():
    env = gym.make(ENV_ID, scenario="straight-clear")
    obs, info = env.reset(seed=0)
    assert set(obs) == {"image", "lidar", "pid"} and INFO_KEYS <= set(info)


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_every_shipped_scenario_stays_inside_its_declared_spaces(name):
    env = LaneKeepingEnv(name)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(25):
        for key, value in obs.items():
            space = env.observation_space[key]
            assert value.dtype == space.dtype and value.shape == space.shape, key
            assert space.contains(value), key
        obs, _, terminated, truncated, info = env.step(rng.uniform(-0.15, 0.15, 2).astype(np.float32) + [0, 0.3])
        if terminated or truncated:
            obs, _ = env.reset()
    image_space = env.observation_space["image"]
    assert image_space.shape == (3, env.scenario.camera.height_px, env.scenario.camera.width_px)
    assert image_space.dtype == np.uint8


def test_action_maps_to_steering_and_target_speed():
    env = make({"ego": {"max_speed_kmh": 36.0, "max_steering_rad": 0.5}})
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert env.vehicle.steering_rad == pytest.approx(0.5)
    assert env.vehicle.target_speed_mps == pytest.approx(10.0)
    env.step(np.array([-0.5, -1.0], dtype=np.float32))
    assert env.vehicle.steering_rad == pytest.approx(-0.25) and env.vehicle.target_speed_mps == 0.0
    action = env.action_type.to_action(0.1, 18.0)
    assert action == pytest.approx([0.2, 0.0])


def test_speed_controller_reaches_the_target():
    env = make({"ego": {"speed_kmh": 5.0, "max_speed_kmh": 30.0}})
    env.reset(seed=0)
    *_, info = drive(env, [0.0, 2 * 20 / 30 - 1], 60)
    assert info["speed_kmh"] == pytest.approx(20.0, abs=0.2)


def test_same_seed_same_episode_different_seed_different_traffic():
    def run(seed):
        env = LaneKeepingEnv("curved-traffic")
        obs, _ = env.reset(seed=seed)
        trace = [env.traffic_boxes().copy(), obs["lidar"].copy()]
        for _ in range(15):
            obs, reward, *_ = env.step(np.array([0.0, 0.3], dtype=np.float32))
            trace += [obs["lidar"].copy(), obs["image"].copy(), np.array([reward])]
        return trace

    a, b, c = run(5), run(5), run(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_drifting_out_of_the_lane_terminates_with_the_fail_penalty():
    # Left lane drifting right: nothing but the lane line is crossed, so the offset rule fires.
    env = make({"ego": {"lane": 0}})
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = drive(env, [0.05, 0.0], 200)
    assert terminated and not truncated
    assert info["end_reason"] == "lane_departure"
    assert abs(info["offset_m"]) > env.scenario.termination.d_reset_m
    assert reward == -env.scenario.reward.r_fail
    # Right lane drifting right: the kerb comes within d_fail of the LiDAR first.
    kerb = make({"ego": {"lane": 1}})
    kerb.reset(seed=0)
    *_, terminated, _, info = drive(kerb, [0.05, 0.0], 200)
    assert terminated and info["end_reason"] == "lidar_proximity" and info["lidar_min_m"] < 2.0


def place_stopped_car_ahead(env, gap_m):
    ego = env.vehicle
    lane = env.network.get_lane(ego.lane_index)
    s, _ = lane.local_coordinates(ego.position)
    blocker = IDMVehicle(
        env.road,
        lane.position(s + gap_m, 0),
        lane.heading_at(s + gap_m),
        speed=0.0,
        target_speed=0.0,
        target_lane_index=ego.lane_index,
        enable_lane_change=False,
    )
    env.road.vehicles.append(blocker)


def test_lidar_proximity_and_collision_end_the_episode():
    env = make({"termination": {"fail_repeats": 2}})
    env.reset(seed=0)
    place_stopped_car_ahead(env, 12.0)
    *_, terminated, _, info = drive(env, [0.0, -0.4], 80)
    assert terminated and info["end_reason"] in ("lidar_proximity", "collision")
    assert info["lidar_min_m"] < 2.5
    crash = make({"termination": {"fail_repeats": 1000}})
    crash.reset(seed=0)
    place_stopped_car_ahead(crash, 12.0)
    *_, terminated, _, info = drive(crash, [0.0, 1.0], 80)
    assert terminated and info["end_reason"] == "collision" and info["crashed"]


def test_duration_and_end_of_road_truncate():
    env = make({"episode": {"duration_s": 2.0}})
    env.reset(seed=0)
    *_, terminated, truncated, info = drive(env, [0.0, 0.3], 100)
    assert truncated and not terminated and info["end_reason"] == "duration"
    assert info["time_s"] == pytest.approx(2.0) and info["completion"] == 1.0
    short = make({"road": {"segments": [{"straight": {"length_m": 45}}]}, "ego": {"speed_kmh": 25}})
    short.reset(seed=0)
    *_, terminated, truncated, info = drive(short, [0.0, 0.6], 200)
    assert truncated and info["end_reason"] == "end_of_road"
    assert set(END_REASONS) >= {info["end_reason"]}


def test_traffic_is_placed_without_overlaps_and_sees_leaders_across_pieces():
    env = LaneKeepingEnv("dense-traffic")
    env.reset(seed=3)
    assert len(env.road.vehicles) == 1 + env.scenario.traffic.vehicles
    assert env.road.neighbour_vehicles_connected_lanes
    lanes = env.scenario.road.lanes
    starts = env.lane_starts_m
    by_lane: dict[int, list[float]] = {}
    for v in env.road.vehicles:
        lane = v.lane_index[2]
        s, _ = env.network.get_lane(v.lane_index).local_coordinates(v.position)
        by_lane.setdefault(lane, []).append(starts[lane, int(v.lane_index[0])] + s)
    gaps_checked = 0
    for positions in by_lane.values():
        gaps = np.diff(sorted(positions))
        assert (gaps >= 12.0 - 1e-6).all()
        gaps_checked += len(gaps)
    assert gaps_checked > 0  # some lane holds two cars or more
    assert set(by_lane) <= set(range(lanes))


def car_on_lane(env, lane: int, s_m: float, speed_mps: float = 0.0) -> IDMVehicle:
    """An IDM car on the centre of lane ``lane`` at arc length ``s_m`` along the road, holding ``speed_mps``."""
    index, local_s = roads.locate(env.network, s_m, lane)
    piece = env.network.get_lane(index)
    car = IDMVehicle(
        env.road,
        piece.position(local_s, 0),
        piece.heading_at(local_s),
        speed=speed_mps,
        target_speed=speed_mps,
        target_lane_index=index,
        enable_lane_change=False,
    )
    env.road.vehicles.append(car)
    return car


def test_the_leader_gap_is_to_the_nearest_car_ahead_in_the_ego_lane_along_the_road():
    # 15 m pieces: a car 40 m on is two pieces ahead, beyond what highway-env's neighbour_vehicles searches.
    env = make({"road": {"segments": [{"straight": {"length_m": 15}}] * 6}, "traffic": {"vehicles": 0}})
    env.reset(seed=0, options={"start": roads.StartPose(lane=1, s_m=5.0)})
    env.vehicle.speed = 0.0  # and a target speed of 0: the ego stays where it is
    ego_s = env.route_position_m(env.vehicle.position, env.vehicle.heading)
    half_lengths_m = env.vehicle.LENGTH
    car_on_lane(env, 0, ego_s + 10.0)  # the other lane
    car_on_lane(env, 1, ego_s + LEADER_RANGE_M + half_lengths_m + 5.0)  # out of range
    info = drive(env, [0.0, -1.0], 1)[-1]
    assert info["leader_gap_m"] is None and info["leader_speed_mps"] is None  # no leader within range
    parked = car_on_lane(env, 1, ego_s + 40.0)
    info = drive(env, [0.0, -1.0], 1)[-1]
    assert info["leader_gap_m"] == pytest.approx(40.0 - half_lengths_m)  # IDM creeps off from rest after this step
    assert info["leader_speed_mps"] == parked.speed
    moving = car_on_lane(env, 1, ego_s + 20.0, speed_mps=3.0)
    info = drive(env, [0.0, -1.0], 1)[-1]
    moved_m = env.route_position_m(moving.position, moving.heading) - (ego_s + 20.0)
    assert info["leader_gap_m"] == pytest.approx(20.0 + moved_m - half_lengths_m) and 0.2 < moved_m < 0.4
    assert info["leader_speed_mps"] == moving.speed


def test_sensors_can_be_added_and_dropped():
    class SpeedSensor:
        key = "speed"

        def space(self):
            return spaces.Box(0.0, 100.0, (1,), dtype=np.float32)

        def observe(self, ego, measured):
            return np.array([ego.speed_kmh], dtype=np.float32)

    scenario = scenario_from_dict(STRAIGHT)
    env = LaneKeepingEnv(scenario, sensors=[LidarSensor(scenario.lidar.beams), SpeedSensor()])
    obs, info = env.reset(seed=0)
    assert set(obs) == {"lidar", "speed"} and obs["speed"][0] == pytest.approx(15.0)
    assert "estimated_offset_m" in info  # the camera still measures for the PID feature and info
    with pytest.raises(ValueError, match="duplicate observation keys"):
        LaneKeepingEnv(scenario, sensors=[ImageSensor(96, 96), ImageSensor(96, 96)])


def test_the_pid_feature_gains_the_speed_offset_with_a_target_speed():
    plain = make()
    assert plain.observation_space["pid"].shape == (1,)
    env = make({"ego": {"speed_kmh": 15.0}, "pid": {"speed_target_kmh": 20.0}})
    assert env.observation_space["pid"].shape == (2,)
    obs, info = env.reset(seed=0)
    assert obs["pid"][1] == pytest.approx((15.0 - 20.0) / 20.0)  # (speed - target) / target
    assert obs["pid"][0] == plain.reset(seed=0)[0]["pid"][0]  # the correction as without the offset
    *_, info = drive(env, [0.0, 1.0], 60)  # to the 30 km/h limit: +0.5, then clipped at 1 from 40 km/h
    obs, *_ = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert obs["pid"][1] == pytest.approx(min((env.vehicle.speed * 3.6 - 20.0) / 20.0, 1.0), abs=1e-6)
    assert make({"pid": {"speed_target_kmh": 5.0}, "ego": {"speed_kmh": 15.0}}).reset(seed=0)[0]["pid"][1] == 1.0
    with pytest.raises(ValueError, match="speed_target_kmh"):
        make({"pid": {"speed_target_kmh": 0}})


def test_reward_terms_are_in_info_and_match_the_offset():
    env = make()
    env.reset(seed=0)
    *_, info = drive(env, [0.0, 0.3], 3)
    terms = info["rewards"]
    assert {"lane", "center", "speed", "lidar", "total"} <= set(terms)
    assert terms["lane"] == pytest.approx(1 - abs(info["offset_m"]) / env.scenario.reward.d_lane_m)


def test_cyclic_starts_cover_the_pose_set_in_one_pass():
    env = make()
    env.reset(seed=11)
    seen = [env.start_pose]
    for _ in range(len(roads.start_poses(env.scenario)) - 1):
        env.reset()
        seen.append(env.start_pose)
    assert sorted(map(repr, seen)) == sorted(map(repr, roads.start_poses(env.scenario)))


@pytest.mark.parametrize("source", ["estimated", "ground_truth"])
def test_pid_feature_reads_no_ground_truth_before_the_detector_sees_paint(source):
    # Fully worn paint in fog: the detector never finds a marking, while the car drifts 2 m right.
    foggy = {**STRAIGHT, "conditions": {"weather": "fog", "marking_wear": 1.0}, "pid": {"source": source}}
    env = LaneKeepingEnv(scenario=scenario_from_dict(foggy))
    env.reset(seed=0)
    for _ in range(10):
        _, _, _, _, info = env.step(np.array([0.6, 0.5], dtype=np.float32))
    assert np.isnan(info["estimated_offset_m"]) and info["offset_m"] > 1.0
    # Only the explicit ground-truth source steers its output from the true offset (clipped at -u_max).
    assert info["pid_u"] == (0.0 if source == "estimated" else -0.8)
