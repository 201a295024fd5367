"""``lkbench bench``: speeds and accuracies measured side by side in one run.

These machines are noisy, so the sides being compared are timed in alternating blocks within one
process and reported as ratios beside the absolute figures.
"""

from __future__ import annotations

import json
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import ContinuousAction, DiscreteMetaAction
from highway_env.road.road import Road, RoadNetwork
from stable_baselines3.common.env_util import make_vec_env

from baselines.agents import BatchedPolicy
from baselines.classical import LaneKeepingAssistant
from baselines.precision import kernel_isa, resolve_precision
from lkbench.captioner_training import condition_frames, slot_accuracy
from lkbench.env import LaneKeepingEnv
from lkbench.evaluation import run_episodes, run_trials_batched
from lkbench.plan import BUDGETS, plan_run
from lkbench.protocol import EVAL_BATCH, EVAL_SEED_BASE, TORCH_THREADS, evaluation_scenario, load_policy, method_env
from lkbench.scenario import Scenario, SensorSettings, load_scenario
from lkbench.semantic.blip import BlipCaptioner
from lkbench.semantic.captioners import build_captioner, with_captioner
from lkbench.semantic.channel import TokenEncoding, semantic_sensors
from lkbench.semantic.learned import LearnedCaptioner
from lkbench.semantic.tiny import write_tiny_blip
from lkbench.sensors.lane_detector import measure_accuracy
from lkbench.sensors.suite import default_sensors
from lkbench.sweep import SweepError, open_backend, run_sweep, sweep_from_dict
from lkbench.wrappers import SensorObservation

__all__ = [
    "run",
    "bench_env",
    "bench_highway_env",
    "bench_lane_detector",
    "bench_semantic",
    "bench_train",
    "bench_eval",
    "bench_sweep",
    "bench_captioner",
    "bench_determinism",
]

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

    def full_step() -> float:
        action = driver(None, full_env)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = full_env.step(action)
        elapsed = time.perf_counter() - start
        if terminated or truncated:
            full_env.reset()
        return elapsed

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
        "full": full_step,
        "bare": bare_stepper(bare_env, type(bare_env.road)),
        "bare_highway_env": bare_stepper(own_env, Road),
    }
    _timed_blocks(sides, min(seconds, 1.0))  # warm-up
    per_step = _timed_blocks(sides, seconds)
    full_s, bare_s = per_step["full"], per_step["bare"]

    env, ego = full_env, full_env.vehicle
    boxes = env.traffic_boxes()
    rng = np.random.default_rng(0)
    size = (ego.LENGTH, ego.WIDTH)
    image = env.rig.camera.render(ego.position, ego.heading, size, boxes, rng)
    sensor_s = _timed_blocks(
        {
            "camera": _timed(lambda: env.rig.camera.render(ego.position, ego.heading, size, boxes, rng)),
            "lidar": _timed(
                lambda: env.rig.lidar.scan(env.lidar_origin(), ego.heading, env.geometry.boundary_segments, boxes)
            ),
            "lane_detector": _timed(lambda: env.rig.lane_detector.detect(image)),
        },
        seconds / 5,
    )
    poses = [(vehicle.position, vehicle.heading) for vehicle in env.road.vehicles]
    lookup_s = _timed_blocks(
        {
            "vectorised": _timed(lambda: [env.network.get_closest_lane_index(*pose) for pose in poses]),
            "highway_env": _timed(lambda: [RoadNetwork.get_closest_lane_index(env.network, *pose) for pose in poses]),
        },
        seconds / 5,
    )
    # A reset on the same road, beside one that draws a new level and builds its road (a scenario family).
    level = env.level
    resets = {"same_road": _timed(lambda: env.reset(options={"level": level}) if level is not None else env.reset())}
    if env.family is not None:
        resets["new_level"] = _timed(lambda: env.reset())
    reset_s = _timed_blocks(resets, seconds / 5)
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
        driver = _lane_follower(env)

        def call() -> float:
            action = driver()
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            elapsed = time.perf_counter() - start
            if terminated or truncated:
                env.reset()
            return elapsed

        return call

    calls = {name: timed_step(env) for name, env in sides.items()}
    _timed_blocks(calls, min(seconds, 1.0))  # warm-up
    per_step = _timed_blocks(calls, seconds)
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


def bench_lane_detector(samples: int = 400, seed: int = 0) -> dict:
    """Mean |estimated - true offset| of the lane detector on both camera views, on the same poses.

    Roads: day/clear straight and curved roads, night rain, fog with worn markings. Static: single
    frames at random lanes, positions and offsets in [-0.8, 0.8] m (no smoothing; the same seed, so
    the same poses, for both views). Driving: every step of two ``pid`` drives with the scenario's
    smoothing, as the PID feature sees it; the error counts frames where a marking was found.

    :returns: ``{view: {scenario: {static_error_m, driving_error_m, found_rate}}}`` for ``bev`` and
        ``front``; ``found_rate`` is the static frames'.
    """
    result: dict = {}
    for view in ("bev", "front"):
        result[view] = {}
        for name in ("straight-clear", "curved-clear", "night-rain", "fog-worn-markings"):
            base = load_scenario(name)
            scenario = base.model_copy(update={"camera": base.camera.model_copy(update={"view": view})})
            static = measure_accuracy(scenario, samples, np.random.default_rng(seed))
            rollout = run_episodes(LaneKeepingEnv(scenario), LaneKeepingAssistant(), episodes=2, seed=seed)
            steps = rollout.steps
            found = steps["lane_found"].to_numpy(bool)
            error = np.abs(steps["estimated_offset_m"] - steps["offset_m"]).to_numpy()[found]
            result[view][name] = {
                "static_error_m": float(static["mean_abs_error_m"]),
                "driving_error_m": float(error.mean()) if error.size else float("nan"),
                "found_rate": float(static["found_rate"]),
            }
    return result


class _StandInEnv(gym.Env):
    """A zero-cost environment with given spaces: a fixed observation, reward 0, fixed-length episodes."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, episode_steps: int):
        self.observation_space, self.action_space = observation_space, action_space
        self.observation = observation_space.sample()
        self.episode_steps = episode_steps
        self.steps = 0
        self.info = {"offset_m": 0.0, "speed_kmh": 0.0}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return self.observation, dict(self.info)

    def step(self, action):
        self.steps += 1
        return self.observation, 0.0, False, self.steps >= self.episode_steps, dict(self.info)


def _learn_seconds(plan, make_env: Callable[[], gym.Env], precision: str, steps: int) -> float:
    """Wall seconds of ``model.learn(steps)`` of a fresh model of ``plan`` in ``precision`` on ``make_env``."""
    settings = plan.settings.model_copy(update={"precision": precision})
    vec_env = make_vec_env(make_env, n_envs=1, seed=0)
    model = plan.method.build_model(vec_env, settings, 0, plan.device, None, steps)
    start = time.perf_counter()
    model.learn(steps)
    elapsed = time.perf_counter() - start
    vec_env.close()
    return elapsed


def bench_train(
    scenario: Scenario,
    method: str = "blip-fuseppo",
    budget: str = "standard",
    rollouts: int = 1,
    repeats: int = 2,
    threads: int = TORCH_THREADS,
    device: str = "cpu",
) -> dict:
    """Training steps/s of ``method`` in fp32 and on the fast path, and the fast path on a zero-cost env.

    Three sides build the same model with the budget's settings and each learn ``rollouts`` rollouts
    (PPO family) or that many 2,048-step stretches, ``repeats`` times in turn: ``fp32`` and
    ``fast`` (the precision ``auto`` resolves to on ``device``: bf16 on a CPU with native bf16) on
    the real environment, ``floor`` the fast path on a stand-in with identical spaces that costs
    nothing, so ``ratio`` = fast / floor says how much of the training time the environment takes
    (1 = none). ``standard_run_minutes`` projects one ``standard`` run (100,000 steps, then its 100
    evaluation trials with ``threads`` worker processes) from the fast rate and the per-step rate of
    :func:`bench_eval` (batched, an untrained model: pessimistic for the evaluation's part). The fp32
    minibatch update is timed alone too, its rate beside a large matrix multiply's (:func:`_update_rate`).
    """
    torch.set_num_threads(threads)
    plan = plan_run(method, scenario, seed=0, budget=budget, device=device, threads=threads)
    fast = resolve_precision("auto", plan.device)
    steps = rollouts * (plan.rollout_steps or 2048)
    real = method_env(plan.method, plan.scenario)
    episode_steps = int(plan.scenario.episode.duration_s * plan.scenario.episode.policy_hz)
    sides: dict[str, tuple[Callable[[], gym.Env], str]] = {
        "fp32": (lambda: method_env(plan.method, plan.scenario), "fp32"),
        "fast": (lambda: method_env(plan.method, plan.scenario), fast),
        "floor": (lambda: _StandInEnv(real.observation_space, real.action_space, episode_steps), fast),
    }
    elapsed = dict.fromkeys(sides, 0.0)
    for repeat in range(repeats):
        order = list(sides) if repeat % 2 == 0 else list(reversed(sides))  # no side always runs first
        for side in order:
            make_env, precision = sides[side]
            elapsed[side] += _learn_seconds(plan, make_env, precision, steps)
    rate = {side: repeats * steps / seconds for side, seconds in elapsed.items()}
    update = _update_rate(plan, real, threads)
    evaluation = bench_eval(scenario, method, 2 * EVAL_BATCH, threads, ("batched",), budget)
    standard = BUDGETS["standard"]
    # Full-length trials (a trained model's mostly are) at the per-step rate measured on an untrained
    # model's short ones, where resets and the workers' start-up weigh more: a pessimistic estimate.
    eval_minutes = standard.eval_trials * episode_steps / evaluation["batched_steps_per_s"] / 60
    return {
        "method": method,
        "budget": budget,
        "camera_px": plan.scenario.camera.width_px,
        "device": plan.device,
        "threads": threads,
        "fast_precision": fast,
        "steps_per_side": repeats * steps,
        "fp32_steps_per_s": rate["fp32"],
        "fast_steps_per_s": rate["fast"],
        "fast_over_fp32": rate["fast"] / rate["fp32"],
        "floor_steps_per_s": rate["floor"],
        "ratio": rate["fast"] / rate["floor"],
        "standard_train_minutes": standard.steps / rate["fast"] / 60,
        "standard_eval_minutes": eval_minutes,
        "standard_run_minutes": standard.steps / rate["fast"] / 60 + eval_minutes,
        **update,
    }


def _update_rate(plan, env: gym.Env, threads: int) -> dict[str, float]:
    """The fp32 minibatch update of ``plan``'s policy (an actor-critic's: PPO family, VL-SAFE) against a
    large matrix multiply on the same ``threads``: its ms, GFLOP/s from the network's FLOP count, and the
    share of the multiply's rate it reaches. Empty for a learner without ``evaluate_actions`` (DDPG)."""
    from lkbench.update_rate import forward_flops_per_sample, matmul_gflops, random_batch, time_updates

    settings = plan.settings.model_copy(update={"precision": "fp32"})
    vec_env = make_vec_env(lambda: env, n_envs=1, seed=0)
    model = plan.method.build_model(vec_env, settings, 0, plan.device, None, plan.steps)
    if not hasattr(model.policy, "evaluate_actions"):
        return {}
    forward = forward_flops_per_sample(model.policy, random_batch(model.observation_space, 1, 0))
    update_s = time_updates(model, model.batch_size, updates=10)
    # Backward: a weight and an input gradient per layer, each as costly as its forward, but no input
    # gradient for the first layer, whose input is the image.
    update_flops = 3.0 * sum(forward.values()) - next(iter(forward.values()))
    update_gflops = update_flops * model.batch_size / update_s / 1e9
    reachable = matmul_gflops(threads)
    return {
        "update_rows": model.batch_size,
        "forward_mflop_per_sample": sum(forward.values()) / 1e6,
        "update_ms": 1e3 * update_s,
        "update_gflops": update_gflops,
        "matmul_gflops": reachable,
        "update_over_matmul": update_gflops / reachable,
    }


KERNEL_CAPS: tuple[tuple[str, str, str, str], ...] = (
    ("AVX512", "avx512", "avx512", "AVX512_CORE"),
    ("AVX2", "avx2", "avx2", "AVX2"),
    ("DEFAULT", "sse41", "default", "SSE41"),
)
"""Instruction sets, best first: the name :func:`baselines.precision.kernel_isa` reports, the CPU
kind it stands for, and the caps that make torch's own kernels (``ATEN_CPU_CAPABILITY``) and oneDNN's
(``ONEDNN_MAX_CPU_ISA``) use no better, as on a CPU that has no better."""
DETERMINISM_BATCH = 64
"""Observations per update of :func:`bench_determinism`: a PPO minibatch before its mirror twins."""


def _fingerprint_updates(space: gym.spaces.Dict, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fused extractor's weights, flat: from seed 0, after the first and after ``steps`` fp32
    updates (fused Adam on one fixed batch, regressed onto fixed random features), on one torch thread."""
    from stable_baselines3.common.preprocessing import preprocess_obs

    from baselines.extractor import FusedExtractor

    torch.set_num_threads(1)
    torch.manual_seed(0)
    extractor = FusedExtractor(space)
    space.seed(0)
    samples = [space.sample() for _ in range(DETERMINISM_BATCH)]
    batch = {key: torch.as_tensor(np.stack([sample[key] for sample in samples])) for key in space.spaces}
    inputs = preprocess_obs(batch, space)
    target = torch.randn(DETERMINISM_BATCH, extractor.features_dim)
    optimiser = torch.optim.Adam(extractor.parameters(), lr=3e-4, fused=True)

    def flat() -> np.ndarray:
        return torch.cat([p.detach().flatten() for p in extractor.parameters()]).numpy().copy()

    weights = [flat()]
    for _ in range(steps):
        loss = ((extractor(inputs) - target) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        weights.append(flat())
    return weights[0], weights[1], weights[-1]


def _fingerprint_side(space: gym.spaces.Dict, steps: int, results: Any) -> None:
    results.put((kernel_isa(), *_fingerprint_updates(space, steps)))


def _capped_updates(space: gym.spaces.Dict, steps: int, aten: str, onednn: str) -> tuple[Any, ...]:
    """The kernels' instruction set and :func:`_fingerprint_updates` in a fresh process whose kernels
    are capped; torch reads the caps once, when it first dispatches, hence the process."""
    import multiprocessing
    import os
    import queue
    from unittest import mock

    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    process = context.Process(target=_fingerprint_side, args=(space, steps, results))
    with mock.patch.dict(os.environ, {"ATEN_CPU_CAPABILITY": aten, "ONEDNN_MAX_CPU_ISA": onednn}):
        process.start()  # a spawned process starts with the environment of this moment
    while True:
        try:
            found = results.get(timeout=1.0)
            break
        except queue.Empty:
            if not process.is_alive():
                raise RuntimeError(f"bench determinism: a side's process ended, exit code {process.exitcode}") from None
    process.join()
    return found


def bench_determinism(
    scenario: Scenario, method: str = "blip-fuseppo", budget: str = "standard", steps: int = 50
) -> dict:
    """Whether fp32 training repeats bit for bit on this machine, and how far it moves where torch's
    kernels use a lesser instruction set, as they do on a CPU without AVX-512 (or without AVX2).

    Each side runs ``steps`` fp32 updates of the method's fused extractor (the CNN and the fusion
    layer: nearly all of a learner's arithmetic) from seed 0 on one fixed batch: ``here`` twice, then
    once per lesser instruction set (:data:`KERNEL_CAPS`) in a fresh process. ``fingerprint`` (the
    weights' hash after the updates) tells two machines with the same lkbench and torch whether their
    fp32 updates agree to the bit: where it differs, their runs cannot repeat each other.
    ``max_abs_weight_change`` (over all weights, after the first update and after the last) measures
    the updates themselves; ``as_ISA_diff_first`` and ``_last`` are the norm of the weights' difference
    from ``here``'s over the norm of ``here``'s change from the start (0: equal; 1: as far apart as the
    updates moved them).
    """
    import hashlib

    plan = plan_run(method, scenario, seed=0, budget=budget)
    env = method_env(plan.method, plan.scenario)
    space = env.observation_space
    env.close()
    here_isa = kernel_isa()
    start, first, last = _fingerprint_updates(space, steps)
    _, first_again, last_again = _fingerprint_updates(space, steps)
    result: dict[str, Any] = {
        "method": method,
        "budget": budget,
        "updates": steps,
        "weights": int(first.size),
        "kernels": here_isa,
        "fingerprint": hashlib.sha256(last.tobytes()).hexdigest()[:16],
        "repeats_bit_for_bit": bool(np.array_equal(last, last_again) and np.array_equal(first, first_again)),
        "max_abs_weight_change_first": float(np.abs(first - start).max()),
        "max_abs_weight_change_last": float(np.abs(last - start).max()),
    }
    names = [name for name, _, _, _ in KERNEL_CAPS]
    lesser = KERNEL_CAPS[names.index(here_isa) + 1 :] if here_isa in names else ()
    for _, kind, aten, onednn in lesser:
        isa, _, capped_first, capped_last = _capped_updates(space, steps, aten, onednn)
        result[f"as_{kind}_kernels"] = isa
        result[f"as_{kind}_fingerprint"] = hashlib.sha256(capped_last.tobytes()).hexdigest()[:16]
        result[f"as_{kind}_diff_first"] = float(np.linalg.norm(capped_first - first) / np.linalg.norm(first - start))
        result[f"as_{kind}_diff_last"] = float(np.linalg.norm(capped_last - last) / np.linalg.norm(last - start))
    return result


def bench_eval(
    scenario: Scenario,
    method: str = "blip-fuseppo",
    trials: int = EVAL_BATCH,
    workers: int = TORCH_THREADS,
    sides: tuple[str, ...] = ("serial", "batched"),
    budget: str = "standard",
    run: Path | None = None,
) -> dict:
    """Evaluation trials per minute, serial and batched, of one model on the same trials.

    ``serial`` is the protocol as it was before batching: one environment, a batch-1 forward per step.
    ``batched`` is the protocol's (:func:`lkbench.protocol.evaluate`): EVAL_BATCH trials in lockstep,
    one fixed-width forward per step, their environments in ``workers`` processes (their start-up
    included). Both drive the same ``trials`` trials of the evaluation (random starts, seeds from
    EVAL_SEED_BASE). The model is the finished run's in ``run`` on its own scenario, else a fresh
    ``method`` model with the ``budget``'s camera and the auto precision; an untrained model leaves
    the lane within seconds, so its trials are short and resets weigh more than in a real evaluation:
    ``*_steps_per_trial`` shows it, and ``*_steps_per_s`` is the rate per step. ``same_trials`` says
    whether both sides logged the same trial lengths and end reasons (batch 1 and a batch of
    EVAL_BATCH differ by ~1e-9 in the actions, which rarely changes a trial).
    """
    from lkbench.run_folder import RunFolder, RunInputError
    from lkbench.scenario import scenario_from_dict

    torch.set_num_threads(TORCH_THREADS)
    if run is not None:
        folder = RunFolder(run)
        folder.require_complete()
        config, chosen = folder.read_config()
        if not chosen.trains:
            raise RunInputError(f"--run: {run} is a {chosen.name} run, which has no model (allowed: a learner's run)")
        run_scenario = scenario_from_dict(config["scenario"], source=str(folder.config_path))
        model = load_policy(chosen, folder.model_path)
        method = chosen.name
    else:
        plan = plan_run(method, scenario, seed=0, budget=budget, device="cpu")
        chosen, run_scenario = plan.method, plan.scenario
        vec_env = make_vec_env(lambda: method_env(chosen, run_scenario), n_envs=1, seed=0)
        model = chosen.build_model(vec_env, plan.settings, 0, "cpu", None, 1)
    eval_scenario = evaluation_scenario(run_scenario)
    make_env = partial(method_env, chosen, eval_scenario)
    seconds, episodes = {}, {}
    for side in sides:
        start = time.perf_counter()
        if side == "serial":
            rollout = run_episodes(
                make_env(), lambda obs, env: model.predict(obs, deterministic=True)[0], trials, EVAL_SEED_BASE
            )
        else:
            policy = BatchedPolicy(model, EVAL_BATCH)
            rollout = run_trials_batched(eval_scenario, make_env, policy, trials, EVAL_SEED_BASE, EVAL_BATCH, workers)
        seconds[side] = time.perf_counter() - start
        episodes[side] = rollout.episodes
    result: dict = {
        "method": method,
        "scenario": eval_scenario.name,
        "model": str(run) if run is not None else "untrained",
        "trials": trials,
        "workers": workers,
    }
    for side in sides:
        steps = int(episodes[side]["steps"].sum())
        result[f"{side}_trials_per_min"] = 60 * trials / seconds[side]
        result[f"{side}_steps_per_s"] = steps / seconds[side]
        result[f"{side}_steps_per_trial"] = steps / trials
    if len(sides) == 2:
        result["batched_over_serial"] = seconds["serial"] / seconds["batched"]
        columns = ["steps", "end_reason"]
        result["same_trials"] = bool(episodes["serial"][columns].equals(episodes["batched"][columns]))
    return result


class _TimedSensor:
    """A sensor whose observe / reset / info calls add their time to ``seconds`` (for shares of a step)."""

    def __init__(self, sensor):
        self.sensor, self.key, self.seconds = sensor, sensor.key, 0.0
        self.reads_scene = getattr(sensor, "reads_scene", False)

    def space(self):
        return self.sensor.space()

    def _timed_call(self, fn, *args):
        start = time.perf_counter()
        value = fn(*args)
        self.seconds += time.perf_counter() - start
        return value

    def observe(self, ego, measured):
        return self._timed_call(self.sensor.observe, ego, measured)

    def reset(self) -> None:
        self._timed_call(self.sensor.reset)

    def info(self) -> dict:
        return self._timed_call(self.sensor.info)


def _ms_per_caption(captioner, encoding, frames: list, scenes: list, calls: int) -> float:
    """Mean ms of a cache miss (caption + encoding) over the recorded frames and facts, in turn."""
    start = time.perf_counter()
    for i in range(calls):
        encoding.encode(captioner.caption(frames[i % len(frames)], scenes[i % len(scenes)]))
    return 1e3 * (time.perf_counter() - start) / calls


def bench_semantic(scenario: Scenario, seconds: float = 5.0, steps: int = 1000) -> dict:
    """The semantic channel's cost: per caption, per 1,000 env steps, and as a share of the step.

    ``steps`` env steps of the ``pid`` driver with BLIP-FusePPO's observation (image, LiDAR, PID,
    ``semantic`` and ``semantic_mirror``) and the ``template`` captioner; the time inside the
    semantic sensors plus the scene facts they read, over the step's time (the driver's own time
    outside), is ``semantic_share_of_step``. Per caption (a cache miss: caption + encoding):
    ``template`` on the facts of that drive; a tiny random BLIP (``lkbench.semantic.tiny``) on its
    frames, for ``seconds / 5``. With ``semantic.captioner: blip`` in the scenario, its own
    checkpoint is timed too (``blip_ms_per_caption``). BLIP runs on one torch thread, as in
    training: on 2 shared cores, two threads made the tiny BLIP 20 times slower.
    """
    configured = (
        build_captioner(scenario.semantic, scenario.source, scenario.camera.view)
        if scenario.semantic.captioner == "blip"
        else None
    )
    template_scenario = with_captioner(scenario, "template")
    semantic = [_TimedSensor(sensor) for sensor in semantic_sensors(template_scenario)]
    env = LaneKeepingEnv(template_scenario, sensors=[*default_sensors(template_scenario), *semantic])
    facts_s = [0.0]
    build_facts = env.scene_observer.facts

    def timed_facts(**kwargs):
        start = time.perf_counter()
        facts = build_facts(**kwargs)
        facts_s[0] += time.perf_counter() - start
        return facts

    env.scene_observer.facts = timed_facts  # type: ignore[method-assign]  # timed in place for this measurement
    driver = LaneKeepingAssistant()
    counted = replace(semantic[0].sensor.counts)  # from our reset on, not the constructor's
    obs, _ = env.reset(seed=0)
    for sensor in semantic:
        sensor.seconds = 0.0  # times from the first timed step on
    facts_s[0] = 0.0
    frames, scenes, resets, step_s = [], [], 1, 0.0
    for _ in range(steps):
        action = driver(obs, env)
        start = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
        step_s += time.perf_counter() - start
        frames.append(env.measurements.image)
        scenes.append(env.measurements.scene)
    primary = semantic[0].sensor
    requests = primary.counts.requests - counted.requests
    hits, misses = primary.counts.hits - counted.hits, primary.counts.misses - counted.misses
    length = scenario.semantic.length
    with tempfile.TemporaryDirectory() as folder:
        tiny = BlipCaptioner(str(write_tiny_blip(Path(folder), "captioning")))
    blip_calls = max(3, int(seconds / 5 / 0.05))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tiny_ms = _ms_per_caption(tiny, TokenEncoding(tiny.vocabulary, length), frames, scenes, blip_calls)
        configured_ms = (
            None
            if configured is None
            else _ms_per_caption(configured, TokenEncoding(configured.vocabulary, length), frames, scenes, blip_calls)
        )
    finally:
        torch.set_num_threads(threads)
    result = {
        "scenario": scenario.name,
        "steps": steps,
        "resets": resets,
        "every_k_steps": scenario.semantic.every_k_steps,
        "template_ms_per_caption": _ms_per_caption(primary.captioner, primary.encoding, frames, scenes, 2000),
        "blip_tiny_ms_per_caption": tiny_ms,
        "captions_per_1000_steps": 1000.0 * requests / steps,
        "captioner_calls_per_1000_steps": 1000.0 * misses / steps,
        "cache_hit_rate": hits / requests,
        "semantic_share_of_step": (sum(s.seconds for s in semantic) + facts_s[0]) / step_s,
        "scene_facts_share_of_step": facts_s[0] / step_s,
        "step_ms": 1e3 * step_s / steps,
    }
    if configured is not None:
        result["blip_ms_per_caption"] = configured_ms
    return result


BENCH_SWEEP_TRIALS = 6
"""Evaluation trials per bench-sweep run: with them a smoke run lasts about 5 s, so per-task overheads stay small."""
BENCH_SWEEP_REPEATS = 3
"""Pairs of sweeps (1 and 2 workers) per backend: one pair alone moved by +-0.15 on this machine."""


CAPTIONER_FRAMES = 300
"""Held-out frames per condition in ``bench captioner``."""


def bench_captioner(model: Path | None = None, frames_per_condition: int = CAPTIONER_FRAMES, calls: int = 2000) -> dict:
    """The learned captioner on held-out frames: per-slot accuracy and exact match per condition, and speed.

    Frames: ``frames_per_condition`` per condition of :data:`~lkbench.captioner_training.CONDITIONS`
    (day, night, rain, fog, worn), rendered from episode seeds training never uses, labelled by the
    template captioner. Speed: ``calls`` single-frame captions (the semantic channel captions one
    frame at a time) of 64 px frames on one torch thread, the caption's text included.

    :param model: a weights folder from ``lkbench captioner train``; None = the shipped weights.
    :returns: ``{"conditions": {name: {"slot_accuracy": {slot: x}, "exact_match": x, "frames": n}},
        "ms_per_caption": x, "model": folder}``.
    """
    import torch

    captioner = LearnedCaptioner(model)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        held_out = condition_frames(frames_per_condition, captioner.card["view"])
        conditions = {name: slot_accuracy(captioner.net, frames) for name, frames in held_out.items()}
        images = held_out["day"].images
        captioner.caption(images[0])  # warm-up
        start = time.perf_counter()
        for i in range(calls):
            captioner.caption(images[i % len(images)])
        ms_per_caption = 1e3 * (time.perf_counter() - start) / calls
    finally:
        torch.set_num_threads(previous_threads)
    return {"conditions": conditions, "ms_per_caption": ms_per_caption, "model": str(captioner.folder)}


def bench_sweep(
    scenario: Scenario, method: str = "blip-fuseppo", runs: int = 8, repeats: int = BENCH_SWEEP_REPEATS
) -> dict:
    """Throughput of the same ``runs`` smoke runs with 1 and 2 workers, on the local and the Ray backend.

    Each backend is opened once with 2 workers (a local pool; a local Ray instance) and warmed up
    by an untimed sweep of two runs, so that every worker has imported lkbench and built its first
    environment, as in a long sweep; "1 worker" is one run in flight on it. Then ``repeats`` pairs
    of sweeps, 1 and 2 workers, the order flipped every other pair so that a machine that drifts
    does not favour one side. The speed-up is the median of the pairs' ratios of ``tasks_wall_s``
    (first run submitted to last result), every ratio beside it; ``*_warm_up_s`` is the opening
    and the warm-up, which a user waits for once per sweep.
    """
    result: dict = {
        "method": method,
        "scenario": scenario.name,
        "runs": runs,
        "budget": "smoke",
        "trials": BENCH_SWEEP_TRIALS,
        "repeats": repeats,
    }
    with tempfile.TemporaryDirectory() as folder:

        def tasks_wall_s(pool, backend: str, workers: int, name: str, seeds: list[int]) -> float:
            spec = sweep_from_dict(
                {
                    "methods": [method],
                    "scenarios": [scenario.source],
                    "seeds": seeds,
                    "budget": "smoke",
                    "trials": BENCH_SWEEP_TRIALS,
                    "workers": workers,
                    "backend": backend,
                    "compare": False,
                    "out": str(Path(folder) / name),
                },
                "bench",
            )
            failed = [o for o in run_sweep(spec, show=False, backend=pool) if o.state != "done"]
            if failed:
                raise RuntimeError(f"bench sweep: {failed[0].folder} {failed[0].state}: {failed[0].detail}")
            return json.loads((Path(spec.out) / "sweep.json").read_text())["tasks_wall_s"]

        for backend in ("local", "ray"):
            started = time.perf_counter()
            try:
                pool = open_backend(backend, 2)
            except SweepError as exc:
                result[f"{backend}_speedup_2_workers"] = None
                result[f"{backend}_note"] = str(exc)
                continue
            try:
                tasks_wall_s(pool, backend, 2, f"{backend}-warm-up", [runs, runs + 1])
                result[f"{backend}_warm_up_s"] = time.perf_counter() - started
                walls: dict[int, list[float]] = {1: [], 2: []}
                for pair in range(repeats):
                    for workers in (1, 2) if pair % 2 == 0 else (2, 1):
                        walls[workers].append(
                            tasks_wall_s(pool, backend, workers, f"{backend}-{workers}-{pair}", list(range(runs)))
                        )
            finally:
                pool.close()
            ratios = [one / two for one, two in zip(walls[1], walls[2])]
            result[f"{backend}_1_worker_tasks_wall_s"] = walls[1]
            result[f"{backend}_2_workers_tasks_wall_s"] = walls[2]
            result[f"{backend}_speedups"] = ratios
            result[f"{backend}_speedup_2_workers"] = float(np.median(ratios))
    return result


def run(
    what: str,
    scenario: Scenario,
    seconds: float = 5.0,
    method: str = "blip-fuseppo",
    repeats: int = BENCH_SWEEP_REPEATS,
    threads: int = TORCH_THREADS,
    device: str = "cpu",
    run_folder: Path | None = None,
    highway_env: str | None = None,
    model: Path | None = None,
) -> dict:
    """Dispatch ``lkbench bench WHAT``; ``env`` with ``highway_env`` times that highway-env id under the wrappers;
    ``captioner`` measures the learned captioner's weights in ``model`` (None: the shipped ones)."""
    if what == "env" and highway_env is not None:
        return bench_highway_env(highway_env, SensorSettings.from_scenario(scenario), seconds)
    if what == "env":
        return bench_env(scenario, seconds)
    if what == "train":
        return bench_train(scenario, method, threads=threads, device=device)
    if what == "eval":
        return bench_eval(scenario, method, trials=2 * EVAL_BATCH, workers=threads, run=run_folder)
    if what == "lane-detector":
        return bench_lane_detector()
    if what == "semantic":
        return bench_semantic(scenario, seconds)
    if what == "sweep":
        return bench_sweep(scenario, method, repeats=repeats)
    if what == "captioner":
        return bench_captioner(model)
    if what == "determinism":
        return bench_determinism(scenario, method)
    raise ValueError(
        f"bench: unknown measurement {what!r} "
        "(allowed: env, lane-detector, train, eval, semantic, captioner, sweep, determinism)"
    )
