"""lkbench's sensors as observation wrappers over highway-env's own environments."""

import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle
from stable_baselines3.common.vec_env import DummyVecEnv

from baselines.fuse_ppo import MirrorPPO, policy_kwargs
from lkbench.scenario import Camera, Pid, SensorSettings, load_scenario
from lkbench.semantic import semantic_sensors
from lkbench.sensors.lidar import LidarScanner
from lkbench.sensors.suite import ImageSensor, LidarSensor, default_sensors
from lkbench.wrappers import (
    ORIGINAL_KEY,
    CameraObservation,
    CaptionObservation,
    LidarObservation,
    PidObservation,
    RoadUnavailable,
    SensorObservation,
)

SETTINGS = SensorSettings()
EMPTY_HIGHWAY = {"vehicles_count": 0, "lanes_count": 3}


def make(env_id: str, **config) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # racetrack-v0 has a newer version
        return gym.make(env_id, config=config) if config else gym.make(env_id)


def steer(env: gym.Env, steering: float = 0.0):
    """A constant action: the steering on racetrack's lateral-only Box, IDLE on highway's meta-actions."""
    if isinstance(env.action_space, gym.spaces.Discrete):
        return 1
    return np.array([steering], dtype=np.float32)


@pytest.mark.parametrize("env_id", ["racetrack-v0", "highway-fast-v0"])
def test_gymnasium_check_env_passes_on_the_wrapped_environment(env_id):
    sensors = default_sensors(SETTINGS) + semantic_sensors(SETTINGS)
    check_env(SensorObservation(make(env_id), sensors, keep_original=True), skip_render_check=True)


@pytest.mark.parametrize("env_id", ["racetrack-v0", "highway-fast-v0"])
def test_each_wrapper_adds_its_documented_entry(env_id):
    camera, lidar = SETTINGS.camera, SETTINGS.lidar
    expected = {
        CameraObservation: {"image": ((3, camera.height_px, camera.width_px), np.uint8)},
        LidarObservation: {"lidar": ((lidar.beams,), np.float32)},
        PidObservation: {"pid": ((1,), np.float32)},
        CaptionObservation: {"semantic": ((32,), np.int64), "semantic_mirror": ((32,), np.int64)},
    }
    for wrapper, entries in expected.items():
        env = wrapper(make(env_id))
        assert set(env.observation_space.spaces) == set(entries)
        obs, info = env.reset(seed=0)
        for _ in range(5):
            for key, (shape, dtype) in entries.items():
                assert obs[key].shape == shape and obs[key].dtype == dtype, (wrapper.__name__, key)
                assert env.observation_space[key].contains(obs[key]), (wrapper.__name__, key)
            obs, *_, info = env.step(steer(env))
        if wrapper is CaptionObservation:
            assert info["caption"].endswith("day, clear.")


def test_wrappers_chain_in_any_order_and_measure_what_one_wrapper_with_both_sensors_does():
    def drive(env):
        obs, _ = env.reset(seed=3)
        trace = [obs]
        for _ in range(8):
            trace.append(env.step(steer(env, 0.1))[0])
        return trace

    one = drive(SensorObservation(make("racetrack-v0"), [ImageSensor(96, 96), LidarSensor(180)]))
    for chained in (
        LidarObservation(CameraObservation(make("racetrack-v0"))),
        CameraObservation(LidarObservation(make("racetrack-v0"))),
    ):
        trace = drive(chained)
        assert set(chained.observation_space.spaces) == {"image", "lidar"}
        for a, b in zip(one, trace):
            assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)


def test_keep_original_keeps_the_environments_own_observation():
    bare = make("racetrack-v0")
    wrapped = LidarObservation(PidObservation(make("racetrack-v0"), keep_original=True))
    assert set(wrapped.observation_space.spaces) == {ORIGINAL_KEY, "pid", "lidar"}
    assert wrapped.observation_space[ORIGINAL_KEY] == bare.observation_space
    expected, _ = bare.reset(seed=1)
    obs, _ = wrapped.reset(seed=1)
    for _ in range(6):
        assert np.array_equal(obs[ORIGINAL_KEY], expected)
        expected = bare.step(steer(bare, -0.2))[0]
        obs = wrapped.step(steer(wrapped, -0.2))[0]
    with pytest.raises(ValueError, match="keep_original over a SensorObservation"):
        CameraObservation(LidarObservation(make("racetrack-v0")), keep_original=True)
    with pytest.raises(ValueError, match=r"observation keys \['lidar'\] are in the wrapped observation"):
        LidarObservation(LidarObservation(make("racetrack-v0")))


def test_the_lidar_sees_the_kerbs_derived_from_the_highway_lanes():
    env = LidarObservation(make("highway-fast-v0", **EMPTY_HIGHWAY))
    obs, _ = env.reset(seed=0)
    ego = env.unwrapped.vehicle
    assert ego.heading == 0.0  # straight along +x; lanes 4 m wide at y = 0, 4, 8, kerbs at -2 and 10
    bumper_y = ego.position[1]
    angles = LidarScanner(SETTINGS.lidar).angles_rad  # beam 0 points left (-y), the last one right (+y)
    range_m = SETTINGS.lidar.range_m
    assert obs["lidar"][0] * range_m == pytest.approx((bumper_y + 2.0) / np.sin(-angles[0]), rel=1e-5)
    assert obs["lidar"][-1] * range_m == pytest.approx((10.0 - bumper_y) / np.sin(angles[-1]), rel=1e-5)


def test_the_pid_error_is_the_offset_from_the_closest_lane_of_the_network():
    pid = Pid(kp=1.0, ki=0.0, kd=0.0, u_max=10.0, source="ground_truth")
    env = PidObservation(make("racetrack-v0"), settings=SensorSettings(pid=pid))
    obs, _ = env.reset(seed=0)
    offsets = []
    for _ in range(10):
        ego = env.unwrapped.vehicle
        _, offset = ego.lane.local_coordinates(ego.position)
        assert obs["pid"][0] == pytest.approx(-offset / pid.u_max, abs=1e-6)
        offsets.append(offset)
        obs, _, terminated, *_ = env.step(steer(env, 0.1))
        if terminated:
            break
    assert max(abs(o) for o in offsets) > 0.5  # the car did leave the centre


def test_captions_describe_the_highway_env_road():
    env = CaptionObservation(make("racetrack-v0"))
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    network = env.unwrapped.road.network
    for lane_id, place in ((0, "left"), (1, "right")):
        lane = network.get_lane(("b", "c", lane_id))  # the first bend: left, radius 20 and 25 m
        ego.position, ego.heading = lane.position(1.0, 0.0), lane.heading_at(1.0)
        ego.on_state_update()
        env.observation(None)  # step 0: a caption now
        primary, mirrored = env.sensors
        assert primary.caption.startswith(f"two lane road curving sharply left, {place} lane")
        assert mirrored.caption.startswith(
            f"two lane road curving sharply right, {'right' if place == 'left' else 'left'}"
        )
    highway = CaptionObservation(make("highway-fast-v0", **EMPTY_HIGHWAY))
    _, info = highway.reset(seed=0)
    assert info["caption"].startswith("straight three lane road") and "no car ahead" in info["caption"]


def test_a_scenarios_sensor_sections_apply_on_any_road():
    night = load_scenario("night-rain")
    env = CameraObservation(make("racetrack-v0"), settings=night)
    assert env.settings.conditions.lighting == "night"
    dark, _ = env.reset(seed=0)
    day, _ = CameraObservation(make("racetrack-v0")).reset(seed=0)
    assert dark["image"].mean() < 0.5 * day["image"].mean()


class _NoLanesEnv(AbstractEnv):
    """A highway-env environment whose road has no lanes (its ego is on no road)."""

    @classmethod
    def default_config(cls) -> dict:
        return {**super().default_config(), "observation": {"type": "LidarObservation"}}  # needs no lane

    def _reset(self) -> None:
        self.road = Road(network=RoadNetwork(), np_random=self.np_random)
        self.vehicle = Vehicle(None, [0.0, 0.0])

    def _reward(self, action) -> float:
        return 0.0

    def _is_terminated(self) -> bool:
        return False

    def _is_truncated(self) -> bool:
        return False


def test_environments_that_cannot_give_what_the_sensors_need_are_refused_naming_the_piece():
    with pytest.raises(TypeError, match="CartPoleEnv is not a highway-env environment"):
        SensorObservation(gym.make("CartPole-v1"))
    with pytest.raises(RoadUnavailable, match="road network: no lanes"):
        SensorObservation(_NoLanesEnv())
    env = SensorObservation(make("highway-fast-v0", **EMPTY_HIGHWAY))
    env.reset(seed=0)
    env.unwrapped.vehicle.lane = None  # as a vehicle made without a road has
    with pytest.raises(RoadUnavailable, match=r"the ego vehicle is on no lane \(vehicle.lane is None"):
        env.observation(None)


@pytest.fixture
def one_torch_thread():
    """One torch thread, as lkbench trains: two fight over this machine's two busy cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_a_fused_ppo_trains_on_wrapped_racetrack(one_torch_thread):
    torch.manual_seed(0)
    settings = SensorSettings(camera=Camera(width_px=48, height_px=48))

    def wrapped():
        sensors = default_sensors(settings) + semantic_sensors(settings)
        return SensorObservation(make("racetrack-v0"), sensors, settings)

    env = DummyVecEnv([wrapped])
    # No mirror augmentation: it mirrors [steering, speed] actions, racetrack's are steering only.
    model = MirrorPPO(
        "MultiInputPolicy",
        env,
        mirror=False,
        policy_kwargs=policy_kwargs(),
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        seed=0,
        device="cpu",
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(256)
    assert model.num_timesteps == 256
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (1, 1) and np.all(np.isfinite(action))
