"""``lkbench bench env``: steps/s of lkbench's environment beside its bare traffic simulation, its sensors,
lane look-up and resets; with ``--highway-env``, a highway-env environment bare and under lkbench's wrappers."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import ContinuousAction, DiscreteMetaAction
from highway_env.road.road import Road, RoadNetwork

from baselines.classical import LaneKeepingAssistant
from lkbench.bench.harness import timed, timed_blocks, timed_env_step
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import Scenario, SensorSettings
from lkbench.semantic.channel import semantic_sensors
from lkbench.sensors.suite import default_sensors
from lkbench.wrappers import SensorObservation

__all__ = ["bench_env", "bench_highway_env"]


def bench_env(scenario: Scenario, seconds: float = 5.0) -> dict:
    """Steps/s of the full environment and of its bare highway-env traffic simulation, and their ratio.

    Both sides drive the same scenario with the classical controller, whose own time is outside
    the timers. The bare side runs ``road.act(); road.step(dt)`` for the same substeps. The sensors
    are then timed one by one on the last pose of the full side, and the closest-lane look-up of
    every vehicle there, lkbench's vectorised one beside highway-env's loop; and a reset on the same road
    beside, on a scenario family, one that draws a new level and builds its road. A third side,
    ``bare_highway_env``, runs the bare simulation on highway-env's own ``Road`` (its neighbour search
    and collision checks) beside lkbench's :class:`~lkbench.traffic_road.TrafficRoad`: the same
    substeps, the same answers.
    """
    driver = LaneKeepingAssistant()
    full_env, bare_env, own_env = LaneKeepingEnv(scenario), LaneKeepingEnv(scenario), LaneKeepingEnv(scenario)
    full_env.reset(seed=0)
    bare_env.reset(seed=0)
    own_env.reset(seed=0)
    substeps = scenario.episode.simulation_hz // scenario.episode.policy_hz
    dt = 1.0 / scenario.episode.simulation_hz
    episode_steps = int(scenario.episode.duration_s * scenario.episode.policy_hz)

    def bare_stepper(env: LaneKeepingEnv, road_class: type[Road]) -> Callable[[], float]:
        env.road.__class__ = road_class  # after each reset too: the env builds its own kind of road
        steps_left = episode_steps

        def bare_step() -> float:
            nonlocal steps_left
            env.action_type.act(driver(None, env))
            start = time.perf_counter()
            for _ in range(substeps):
                env.road.act()
                env.road.step(dt)
            elapsed = time.perf_counter() - start
            steps_left -= 1
            if env.vehicle.crashed or steps_left <= 0:
                env.reset()
                env.road.__class__ = road_class
                steps_left = episode_steps
            return elapsed

        return bare_step

    sides = {
        "full": timed_env_step(full_env, lambda: driver(None, full_env)),
        "bare": bare_stepper(bare_env, type(bare_env.road)),
        "bare_highway_env": bare_stepper(own_env, Road),
    }
    timed_blocks(sides, min(seconds, 1.0))  # warm-up
    per_step = timed_blocks(sides, seconds)
    full_s, bare_s = per_step["full"], per_step["bare"]

    env, ego = full_env, full_env.vehicle
    boxes = env.traffic_boxes()
    rng = np.random.default_rng(0)
    size = (ego.LENGTH, ego.WIDTH)
    image = env.rig.camera.render(ego.position, ego.heading, size, boxes, rng)
    sensor_s = timed_blocks(
        {
            "camera": timed(lambda: env.rig.camera.render(ego.position, ego.heading, size, boxes, rng)),
            "lidar": timed(
                lambda: env.rig.lidar.scan(env.lidar_origin(), ego.heading, env.geometry.boundary_segments, boxes)
            ),
            "lane_detector": timed(lambda: env.rig.lane_detector.detect(image)),
        },
        seconds / 5,
    )
    poses = [(vehicle.position, vehicle.heading) for vehicle in env.road.vehicles]
    lookup_s = timed_blocks(
        {
            "vectorised": timed(lambda: [env.network.get_closest_lane_index(*pose) for pose in poses]),
            "highway_env": timed(lambda: [RoadNetwork.get_closest_lane_index(env.network, *pose) for pose in poses]),
        },
        seconds / 5,
    )
    # A reset on the same road, beside one that draws a new level and builds its road (a scenario family).
    level = env.level
    resets = {"same_road": timed(lambda: env.reset(options={"level": level}) if level is not None else env.reset())}
    if env.family is not None:
        resets["new_level"] = timed(lambda: env.reset())
    reset_s = timed_blocks(resets, seconds / 5)
    return {
        "scenario": scenario.name,
        "traffic_vehicles": scenario.traffic.vehicles,
        "reset_ms": 1e3 * reset_s["same_road"],
        **({"new_level_reset_ms": 1e3 * reset_s["new_level"]} if "new_level" in reset_s else {}),
        "full_steps_per_s": 1.0 / full_s,
        "bare_steps_per_s": 1.0 / bare_s,
        "full_over_bare_time": full_s / bare_s,
        "extra_over_bare_time": (full_s - bare_s) / bare_s,
        "full_step_ms": 1e3 * full_s,
        "bare_step_ms": 1e3 * bare_s,
        "highway_env_bare_step_ms": 1e3 * per_step["bare_highway_env"],
        "traffic_road_speedup": per_step["bare_highway_env"] / bare_s,
        "camera_ms": 1e3 * sensor_s["camera"],
        "lidar_ms": 1e3 * sensor_s["lidar"],
        "lane_detector_ms": 1e3 * sensor_s["lane_detector"],
        "lane_pieces": sum(len(lanes) for ends in env.network.graph.values() for lanes in ends.values()),
        "lane_lookup_us": 1e6 * lookup_s["vectorised"] / len(poses),
        "highway_env_lane_lookup_us": 1e6 * lookup_s["highway_env"] / len(poses),
        "lane_lookup_speedup": lookup_s["highway_env"] / lookup_s["vectorised"],
    }


def _lane_follower(env: gym.Env) -> Callable[[], Any]:
    """A driver of a highway-env environment that keeps its lane: pure pursuit of the lane centre 1 s ahead
    (continuous steering), IDLE (discrete meta-actions), else seeded random actions."""
    base, space = env.unwrapped, env.action_space
    assert isinstance(base, AbstractEnv)
    action_type = base.action_type
    if isinstance(action_type, DiscreteMetaAction):
        return lambda: action_type.actions_indexes["IDLE"]
    if not (isinstance(action_type, ContinuousAction) and action_type.lateral):
        space.seed(0)
        return space.sample

    def steer() -> np.ndarray:
        ego = base.vehicle
        s, _ = ego.lane.local_coordinates(ego.position)
        ahead_m = max(4.0, ego.speed)
        dx, dy = ego.lane.position(s + ahead_m, 0.0) - ego.position
        bearing = float(np.arctan2(dy, dx)) - ego.heading
        steering = np.arctan(ego.LENGTH * np.sin(bearing) / ahead_m)
        low, high = action_type.steering_range
        lateral = np.clip(2 * (steering - low) / (high - low) - 1, -1.0, 1.0)
        return np.array([0.0, lateral] if action_type.longitudinal else [lateral], dtype=np.float32)

    return steer


def bench_highway_env(env_id: str, settings: SensorSettings, seconds: float = 5.0) -> dict:
    """Steps/s of a highway-env environment bare and under lkbench's sensor wrappers, and their ratios.

    Three copies of ``env_id`` (``gym.make``) drive side by side, in alternating blocks, each with
    the same lane-following driver, whose own time is outside the timers: ``bare`` as highway-env
    makes it; ``wrapped`` under :class:`~lkbench.wrappers.SensorObservation` with image, LiDAR and
    PID, the sensors of lkbench's own goal (at most half a bare step added); ``captioned`` with
    the semantic channel as well (``semantic`` and ``semantic_mirror``, the settings' captioner).
    A step is ``env.step``: the environment's own observation and reward included on every side.
    Resets are outside the timers.
    """
    sensors = default_sensors(settings)
    bare = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's notes on the id (e.g. a newer version): shown once, above
        wrapped = SensorObservation(gym.make(env_id), sensors, settings)
        captioned = SensorObservation(gym.make(env_id), [*sensors, *semantic_sensors(settings)], settings)
    sides: dict[str, gym.Env] = {"bare": bare, "wrapped": wrapped, "captioned": captioned}

    def timed_step(env: gym.Env) -> Callable[[], float]:
        env.reset(seed=0)
        return timed_env_step(env, _lane_follower(env))

    calls = {name: timed_step(env) for name, env in sides.items()}
    timed_blocks(calls, min(seconds, 1.0))  # warm-up
    per_step = timed_blocks(calls, seconds)
    bare_s = per_step["bare"]
    road = wrapped.road
    assert road is not None  # derived at the first reset
    return {
        "highway_env": env_id,
        "sensors": ", ".join(str(sensor.key) for sensor in sensors),
        "lane_pieces": len(road.lane_order),
        "kerb_segments": len(road.geometry.boundary_segments),
        "bare_step_ms": 1e3 * bare_s,
        "wrapped_step_ms": 1e3 * per_step["wrapped"],
        "captioned_step_ms": 1e3 * per_step["captioned"],
        "bare_steps_per_s": 1.0 / bare_s,
        "wrapped_steps_per_s": 1.0 / per_step["wrapped"],
        "wrapped_over_bare_time": per_step["wrapped"] / bare_s,
        "extra_over_bare_time": (per_step["wrapped"] - bare_s) / bare_s,
        "captioned_over_bare_time": per_step["captioned"] / bare_s,
    }
