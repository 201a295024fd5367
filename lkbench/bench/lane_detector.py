"""``lkbench bench lane-detector``: the lane detector's offset error on both camera views, on the same poses."""

from __future__ import annotations

import numpy as np

from baselines.classical import LaneKeepingAssistant
from lkbench.env import LaneKeepingEnv
from lkbench.evaluation import run_episodes
from lkbench.scenario import load_scenario
from lkbench.sensors.lane_detector import measure_accuracy

__all__ = ["bench_lane_detector"]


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
