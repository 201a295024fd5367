"""Rollouts: drive episodes with any controller and keep per-step and per-episode logs.

Two drivers share one log format. :func:`run_episodes` drives one environment with any controller
``act(obs, env) -> action`` (the classical controller reads the env; videos hook into every step).
:func:`run_trials_batched` steps up to ``width`` trials in lockstep, in this process or spread over
worker processes, and asks a batch policy (:class:`~baselines.agents.BatchedPolicy`) for all their
actions in one call per step; each trial is still reset with its own seed and ends on its own, and
its log is the one it gets driven alone (``lockstep=False``).
The logs are what :mod:`lkbench.metrics` turns into the evaluation metrics.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from lkbench.env import LaneKeepingEnv
from lkbench.metrics import compute_metrics
from lkbench.scenario import Scenario
from lkbench.termination import DEPARTURES, EndReason

__all__ = [
    "Rollout",
    "Controller",
    "BatchPolicy",
    "run_episodes",
    "run_trials_batched",
    "LOGGED_STEP_COLUMNS",
    "LOGGED_EPISODE_COLUMNS",
]

Controller = Callable[[Any, LaneKeepingEnv], np.ndarray]
BatchPolicy = Callable[[dict[str, np.ndarray]], np.ndarray]
"""``width`` observations (a dict of arrays, one row per slot) -> ``(width, action_dim)`` actions."""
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
    "leader_gap_m",
    "leader_speed_mps",
)
"""Per-step log columns; ``steering`` in radians, ``leader_gap_m`` bumper to bumper to the car ahead in the
ego's lane (NaN: none within :data:`lkbench.env.LEADER_RANGE_M`), ``leader_speed_mps`` its speed.
Logs written before the leader columns were added lack them (:mod:`lkbench.metrics` reads both)."""
LOGGED_EPISODE_COLUMNS = (
    "trial",
    "seed",
    "steps",
    "return",
    "departed",
    "collided",
    "completion",
    "end_reason",
    "level",
    "start_lane",
    "lane_width_m",
    "lighting",
    "weather",
    "marking_wear",
)
"""Per-episode log columns; ``level`` is the family level driven (-1: not a family), ``start_lane`` the ego's
start lane from the left, the last four the episode's road and conditions. Logs written before the columns
from ``level`` on were added lack them."""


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


def _step_row(trial: int, reward: float, info: dict) -> tuple:
    return (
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
        math.nan if info["leader_gap_m"] is None else info["leader_gap_m"],
        math.nan if info["leader_speed_mps"] is None else info["leader_speed_mps"],
    )


def _episode_row(trial: int, seed: int, steps: int, total: float, info: dict) -> tuple:
    reason = info["end_reason"]
    return (
        trial,
        seed,
        steps,
        total,
        reason in DEPARTURES,
        reason == EndReason.COLLISION,
        info["completion"],
        reason,
        -1 if info["level"] is None else info["level"],
        info["start_lane"],
        info["lane_width_m"],
        info["lighting"],
        info["weather"],
        info["marking_wear"],
    )


@dataclass
class _TrialLogs:
    """Each trial's step rows and its episode row, put in trial order however the trials interleaved."""

    steps: dict[int, list[tuple]] = field(default_factory=dict)
    episodes: dict[int, tuple] = field(default_factory=dict)

    def rollout(self, scenario: Scenario) -> Rollout:
        order = sorted(self.episodes)
        return Rollout(
            steps=pd.DataFrame([row for trial in order for row in self.steps[trial]], columns=LOGGED_STEP_COLUMNS),
            episodes=pd.DataFrame([self.episodes[trial] for trial in order], columns=LOGGED_EPISODE_COLUMNS),
            lane_width_m=scenario.road.lane_width_m,
            target_speed_kmh=scenario.reward.v_target_kmh,
        )


def run_episodes(
    env: LaneKeepingEnv,
    act: Controller,
    episodes: int,
    seed: int,
    on_step: Callable[[LaneKeepingEnv, dict], None] | None = None,
) -> Rollout:
    """Drive ``episodes`` episodes, episode ``i`` reset with seed ``seed + i``.

    ``on_step(env, info)`` is called after the reset and after every step (videos use it). A controller
    with a ``reset()`` method (one that keeps state between steps) has it called after every reset.
    """
    if episodes < 1:
        raise ValueError(f"episodes: {episodes} (allowed: >= 1)")
    logs = _TrialLogs()
    forget = getattr(act, "reset", None)
    for trial in range(episodes):
        obs, info = env.reset(seed=seed + trial)
        if callable(forget):
            forget()
        if on_step:
            on_step(env, info)
        rows = logs.steps[trial] = []
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs, env))
            done = terminated or truncated
            total += reward
            rows.append(_step_row(trial, reward, info))
            if on_step:
                on_step(env, info)
        logs.episodes[trial] = _episode_row(trial, seed + trial, len(rows), total, info)
    return logs.rollout(env.family or env.scenario)  # a family's metrics are normalised by its own lane width


StepResult = tuple[Any, float, bool, dict]
"""What a slot returns for one step: observation, reward, done, info."""


class _LocalSlots:
    """Trial slots stepped in this process."""

    def __init__(self, make_env: Callable[[], LaneKeepingEnv], slots: list[int]):
        self.envs = {slot: make_env() for slot in slots}

    def reset(self, seeds: dict[int, int]) -> dict[int, Any]:
        return {slot: self.envs[slot].reset(seed=seed)[0] for slot, seed in seeds.items()}

    def step(self, actions: dict[int, np.ndarray]) -> dict[int, StepResult]:
        results = {}
        for slot, action in actions.items():
            obs, reward, terminated, truncated, info = self.envs[slot].step(action)
            results[slot] = (obs, float(reward), terminated or truncated, info)
        return results

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


def _worker(connection, make_env: Callable[[], LaneKeepingEnv], slots: list[int]) -> None:
    """A worker process: owns ``slots`` and answers ``(command, argument)`` messages until ``close``."""
    local = _LocalSlots(make_env, slots)
    try:
        while True:
            command, argument = connection.recv()
            if command == "close":
                break
            try:
                connection.send(("ok", getattr(local, command)(argument)))
            except Exception as exc:  # reported to the driver, which raises it
                connection.send(("error", f"{type(exc).__name__}: {exc}"))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        local.close()
        connection.close()


class _WorkerSlots:
    """Trial slots spread over worker processes (spawned: a forked torch can hang), stepped in parallel."""

    def __init__(self, make_env: Callable[[], LaneKeepingEnv], slots: list[int], workers: int):
        context = multiprocessing.get_context("spawn")
        self.owner: dict[int, Any] = {}
        self.connections, self.processes = [], []
        for share in np.array_split(np.array(slots), workers):
            mine, theirs = context.Pipe()
            process = context.Process(target=_worker, args=(theirs, make_env, share.tolist()), daemon=True)
            process.start()
            theirs.close()
            self.connections.append(mine)
            self.processes.append(process)
            self.owner.update({int(slot): mine for slot in share})

    def _ask(self, command: str, by_slot: dict[int, Any]) -> dict[int, Any]:
        asked = []
        for connection in self.connections:
            part = {slot: value for slot, value in by_slot.items() if self.owner[slot] is connection}
            if part:
                connection.send((command, part))
                asked.append(connection)
        answers: dict[int, Any] = {}
        for connection in asked:
            try:
                status, answer = connection.recv()
            except EOFError:
                raise RuntimeError("an evaluation worker process died") from None
            if status == "error":
                raise RuntimeError(f"in an evaluation worker: {answer}")
            answers.update(answer)
        return answers

    def reset(self, seeds: dict[int, int]) -> dict[int, Any]:
        return self._ask("reset", seeds)

    def step(self, actions: dict[int, np.ndarray]) -> dict[int, StepResult]:
        return self._ask("step", actions)

    def close(self) -> None:
        for connection in self.connections:
            try:
                connection.send(("close", None))
            except OSError:
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()


def run_trials_batched(
    scenario: Scenario,
    make_env: Callable[[], LaneKeepingEnv],
    policy: BatchPolicy,
    trials: int,
    seed: int,
    width: int,
    workers: int = 1,
    lockstep: bool = True,
) -> Rollout:
    """Drive ``trials`` trials of ``scenario``, trial ``i`` reset with seed ``seed + i``, ``width`` at a time
    in lockstep; ``make_env()`` builds the environment of one slot.

    Every step ``policy`` gets one batch of ``width`` rows and the trials in flight step together.
    Trial ``i`` always sits in row ``i mod width`` (slot ``i mod width`` drives trials ``s, s + width,
    ...`` one after the other): a forward's rows do not mix, but their last bits can depend on the
    row's place in the batch, so a trial's place is fixed. Rows of idle slots hold a stale
    observation and their actions are unused. With ``workers`` > 1 the slots' environments live in
    that many processes (``make_env`` must pickle). ``lockstep=False`` drives one trial at a time
    through the same forward, each in its own row: the serial protocol, with identical logs.
    """
    if trials < 1:
        raise ValueError(f"trials: {trials} (allowed: >= 1)")
    if lockstep:
        queues = {slot: iter(range(slot, trials, width)) for slot in range(min(width, trials))}
    else:
        queues = {0: iter(range(trials))}
    processes = min(workers, len(queues))
    slot_ids = list(queues)
    slots = _WorkerSlots(make_env, slot_ids, processes) if processes > 1 else _LocalSlots(make_env, slot_ids)
    logs = _TrialLogs()
    running: dict[int, list] = {}  # slot -> [trial, return so far]
    batch: dict[str, np.ndarray] = {}

    def start(free: list[int]) -> None:
        seeds = {}
        for slot in free:
            trial = next(queues[slot], None)
            if trial is None:
                running.pop(slot, None)
                continue
            running[slot] = [trial, 0.0]
            logs.steps[trial] = []
            seeds[slot] = seed + trial
        for slot, obs in slots.reset(seeds).items():
            put(running[slot][0] % width, obs)

    def put(row: int, obs: dict[str, np.ndarray]) -> None:
        if not batch:
            batch.update({key: np.zeros((width, *np.shape(v)), np.asarray(v).dtype) for key, v in obs.items()})
        for key, value in obs.items():
            batch[key][row] = value

    try:
        start(slot_ids)
        while running:
            actions = policy(batch)
            asked = {slot: actions[trial % width] for slot, (trial, _) in running.items()}
            finished = []
            for slot, (obs, reward, done, info) in slots.step(asked).items():
                trial, total = running[slot][0], running[slot][1] + reward
                running[slot][1] = total
                rows = logs.steps[trial]
                rows.append(_step_row(trial, reward, info))
                if done:
                    logs.episodes[trial] = _episode_row(trial, seed + trial, len(rows), total, info)
                    finished.append(slot)
                else:
                    put(trial % width, obs)
            if finished:
                start(finished)
    finally:
        slots.close()
    return logs.rollout(scenario)
