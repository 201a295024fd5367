"""``lkbench bench``: speeds and accuracies measured side by side in one run.

These machines are noisy, so the sides being compared are timed in alternating blocks within one
process and reported as ratios beside the absolute figures.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from lkbench.scenario import Scenario, load_scenario

__all__ = ["run", "bench_env", "bench_lane_detector"]

BLOCK_STEPS = 50
"""Calls per block before switching side."""


def _timed_blocks(sides: dict[str, Callable[[], float]], seconds: float) -> dict[str, float]:
    """Mean seconds per call of each side; every call returns the time of its own measured part.

    Sides run in alternating blocks of BLOCK_STEPS calls until each has spent ``seconds``, so that
    a slow spell of the machine falls on all of them alike.
    """
    spent = {name: 0.0 for name in sides}
    calls = {name: 0 for name in sides}
    while min(spent.values()) < seconds:
        for name, call in sides.items():
            for _ in range(BLOCK_STEPS):
                spent[name] += call()
            calls[name] += BLOCK_STEPS
    return {name: spent[name] / calls[name] for name in sides}


def _timed(fn: Callable[[], object]) -> Callable[[], float]:
    def call() -> float:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    return call


def bench_env(scenario: Scenario, seconds: float = 5.0) -> dict:
    """Steps/s of the full environment and of its bare highway-env traffic simulation, and their ratio.

    Both sides drive the same scenario with the classical controller, whose own time is outside
    the timers. The bare side runs ``road.act(); road.step(dt)`` for the same substeps. The sensors
    are then timed one by one on the last pose of the full side.
    """
    from baselines.classical import LaneKeepingAssistant
    from lkbench.env import LaneKeepingEnv

    driver = LaneKeepingAssistant()
    full_env, bare_env = LaneKeepingEnv(scenario), LaneKeepingEnv(scenario)
    full_env.reset(seed=0)
    bare_env.reset(seed=0)
    substeps = scenario.episode.simulation_hz // scenario.episode.policy_hz
    dt = 1.0 / scenario.episode.simulation_hz
    steps_left = {"bare": int(scenario.episode.duration_s * scenario.episode.policy_hz)}

    def full_step() -> float:
        action = driver(None, full_env)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = full_env.step(action)
        elapsed = time.perf_counter() - start
        if terminated or truncated:
            full_env.reset()
        return elapsed

    def bare_step() -> float:
        bare_env.action_type.act(driver(None, bare_env))
        start = time.perf_counter()
        for _ in range(substeps):
            bare_env.road.act()
            bare_env.road.step(dt)
        elapsed = time.perf_counter() - start
        steps_left["bare"] -= 1
        if bare_env.vehicle.crashed or steps_left["bare"] <= 0:
            bare_env.reset()
            steps_left["bare"] = int(scenario.episode.duration_s * scenario.episode.policy_hz)
        return elapsed

    _timed_blocks({"full": full_step, "bare": bare_step}, min(seconds, 1.0))  # warm-up
    per_step = _timed_blocks({"full": full_step, "bare": bare_step}, seconds)
    full_s, bare_s = per_step["full"], per_step["bare"]

    env, ego = full_env, full_env.vehicle
    boxes = env.traffic_boxes()
    rng = np.random.default_rng(0)
    size = (ego.LENGTH, ego.WIDTH)
    image = env.camera.render(ego.position, ego.heading, size, boxes, rng)
    sensor_s = _timed_blocks({
        "camera": _timed(lambda: env.camera.render(ego.position, ego.heading, size, boxes, rng)),
        "lidar": _timed(lambda: env.lidar.scan(env.lidar_origin(), ego.heading, env.geometry.boundary_segments, boxes)),
        "lane_detector": _timed(lambda: env.lane_detector.detect(image)),
    }, seconds / 5)
    return {
        "scenario": scenario.name,
        "traffic_vehicles": scenario.traffic.vehicles,
        "full_steps_per_s": 1.0 / full_s,
        "bare_steps_per_s": 1.0 / bare_s,
        "full_over_bare_time": full_s / bare_s,
        "extra_over_bare_time": (full_s - bare_s) / bare_s,
        "full_step_ms": 1e3 * full_s,
        "bare_step_ms": 1e3 * bare_s,
        "camera_ms": 1e3 * sensor_s["camera"],
        "lidar_ms": 1e3 * sensor_s["lidar"],
        "lane_detector_ms": 1e3 * sensor_s["lane_detector"],
    }


def bench_lane_detector(samples: int = 400, seed: int = 0) -> dict:
    """Mean |estimated - true offset| of the lane detector: day/clear straight and curved roads, night rain, fog.

    Static: single frames at random lanes, positions and offsets in [-0.8, 0.8] m (no smoothing).
    Driving: every step of ``pid`` drives with the scenario's smoothing, as the PID feature sees it.
    """
    from baselines.classical import LaneKeepingAssistant
    from lkbench.env import LaneKeepingEnv
    from lkbench.evaluation import run_episodes
    from lkbench.sensors.lane_detector import measure_accuracy

    result: dict = {}
    for name in ("straight-clear", "curved-clear", "night-rain", "fog-worn-markings"):
        scenario = load_scenario(name)
        static = measure_accuracy(scenario, samples, np.random.default_rng(seed))
        rollout = run_episodes(LaneKeepingEnv(scenario), LaneKeepingAssistant(), episodes=2, seed=seed)
        steps = rollout.steps
        found = steps["lane_found"].to_numpy(bool)
        error = np.abs(steps["estimated_offset_m"] - steps["offset_m"]).to_numpy()[found]
        key = name.replace("-", "_")
        result[f"{key}_static_mean_abs_error_m"] = float(static["mean_abs_error_m"])
        result[f"{key}_static_found_rate"] = float(static["found_rate"])
        result[f"{key}_driving_mean_abs_error_m"] = float(error.mean()) if error.size else float("nan")
        result[f"{key}_driving_found_rate"] = float(found.mean())
    return result


def run(what: str, scenario: Scenario, seconds: float = 5.0) -> dict:
    """Dispatch ``lkbench bench WHAT``."""
    if what == "env":
        return bench_env(scenario, seconds)
    if what == "lane-detector":
        return bench_lane_detector()
    raise ValueError(f"bench: unknown measurement {what!r} (allowed: env, lane-detector)")
