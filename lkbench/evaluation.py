"""Rollouts: drive episodes with any controller and keep per-step and per-episode logs.

A controller is any callable ``act(obs, env) -> action``; learned policies are wrapped into one
by the agents. The logs are what :mod:`lkbench.metrics` turns into the evaluation metrics.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from lkbench.env import LaneKeepingEnv
from lkbench.metrics import compute_metrics
from lkbench.termination import DEPARTURES, EndReason

__all__ = ["Rollout", "Controller", "run_episodes", "LOGGED_STEP_COLUMNS", "LOGGED_EPISODE_COLUMNS"]

Controller = Callable[[Any, LaneKeepingEnv], np.ndarray]
LOGGED_STEP_COLUMNS = (
    "trial",
    "t",
    "offset_m",
    "speed_kmh",
    "steering",
    "reward",
    "lidar_min_m",
    "estimated_offset_m",
    "lane_found",
    "caption",
)
LOGGED_EPISODE_COLUMNS = ("trial", "seed", "steps", "return", "departed", "collided", "completion", "end_reason")


@dataclass
class Rollout:
    """Logs of a set of episodes: ``steps`` (one row per step) and ``episodes`` (one row per episode)."""

    steps: pd.DataFrame
    episodes: pd.DataFrame
    lane_width_m: float
    target_speed_kmh: float

    def metrics(self) -> dict[str, float]:
        """The evaluation metrics over these episodes."""
        return compute_metrics(self.steps, self.episodes, self.lane_width_m, self.target_speed_kmh)


def run_episodes(
    env: LaneKeepingEnv,
    act: Controller,
    episodes: int,
    seed: int,
    on_step: Callable[[LaneKeepingEnv, dict], None] | None = None,
) -> Rollout:
    """Drive ``episodes`` episodes, episode ``i`` reset with seed ``seed + i``.

    ``on_step(env, info)`` is called after the reset and after every step (videos use it).
    """
    if episodes < 1:
        raise ValueError(f"episodes: {episodes} (allowed: >= 1)")
    step_rows: list[tuple] = []
    episode_rows: list[tuple] = []
    for trial in range(episodes):
        obs, info = env.reset(seed=seed + trial)
        if on_step:
            on_step(env, info)
        total, count, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs, env))
            done = terminated or truncated
            total += reward
            count += 1
            step_rows.append(
                (
                    trial,
                    info["time_s"],
                    info["offset_m"],
                    info["speed_kmh"],
                    info["steering_rad"],
                    reward,
                    info["lidar_min_m"],
                    info["estimated_offset_m"],
                    info["lane_found"],
                    info.get("caption", ""),
                )
            )
            if on_step:
                on_step(env, info)
        reason = info["end_reason"]
        episode_rows.append(
            (
                trial,
                seed + trial,
                count,
                total,
                reason in DEPARTURES,
                reason == EndReason.COLLISION,
                info["completion"],
                reason,
            )
        )
    return Rollout(
        steps=pd.DataFrame(step_rows, columns=LOGGED_STEP_COLUMNS),
        episodes=pd.DataFrame(episode_rows, columns=LOGGED_EPISODE_COLUMNS),
        lane_width_m=env.scenario.road.lane_width_m,
        target_speed_kmh=env.scenario.reward.v_target_kmh,
    )
