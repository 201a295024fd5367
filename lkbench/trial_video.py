"""One trial of the protocol driven again with the camera recorded (``lkbench eval --policy ... --video``).

Trial i is driven as :func:`~lkbench.protocol.evaluate` drove it: reset with seed ``EVAL_SEED_BASE + i``
from a ``random`` start, a ``predict`` policy asked on a batch of exactly ``EVAL_BATCH`` rows with the
trial in row ``i mod EVAL_BATCH`` on one torch thread (a forward's rows do not mix, so the other rows'
contents do not matter; its shape and the row's place do, and they are the evaluation's), a controller
one observation at a time. So the video shows the drive that the evaluation's per-step log records as
trial i.

Torch and the environment load with this module: :mod:`lkbench.outside` (``--video``) and
:mod:`lkbench.clips` import it where they drive.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.agents import BatchedPolicy
from baselines.registry import Method
from lkbench.evaluation import run_episodes
from lkbench.protocol import (
    EVAL_BATCH,
    EVAL_SEED_BASE,
    TORCH_THREADS,
    evaluation_levels,
    evaluation_scenario,
    method_env,
)
from lkbench.scenario import Scenario
from lkbench.video import EpisodeRecorder

__all__ = ["drive_trial", "record_trial"]


class _OneRow:
    """A batch policy asked one observation at a time, in row ``row`` of a batch of ``width`` rows."""

    def __init__(self, policy: Any, width: int, row: int):
        self.policy, self.width, self.row = policy, width, row
        self.batch: dict[str, np.ndarray] = {}

    def __call__(self, obs: dict[str, Any], env: Any) -> np.ndarray:
        if not self.batch:
            self.batch = {key: np.zeros((self.width, *np.shape(v)), np.asarray(v).dtype) for key, v in obs.items()}
        for key, value in obs.items():
            self.batch[key][self.row] = value
        return self.policy(self.batch)[self.row]


def drive_trial(
    method: Method, scenario: Scenario, model: Any, on_step: Callable[[Any, dict], None], trial: int = 0
) -> Any:
    """Drive trial ``trial`` of the protocol on ``scenario`` again, calling ``on_step(env, info)`` after its reset
    and every step on an environment that renders its camera (``render_mode='rgb_array'``).

    :param method: the row the evaluation drove (its observation keys, its environment).
    :param scenario: the evaluated scenario, as given to :func:`~lkbench.protocol.evaluate`.
    :param model: what the evaluation drove: a model with ``predict``, a controller ``(obs, env) -> action``,
        or None for a classical method's own controller.
    :param on_step: what takes each frame, e.g. :meth:`lkbench.video.FirstEpisode.on_step`.
    :param trial: which trial (on a family: which test level).
    :return: the trial's :class:`~lkbench.evaluation.Rollout` (its per-step log is the evaluation's trial
        ``trial``, numbered 0 in the rollout).
    """
    driven = evaluation_scenario(scenario)
    env = method_env(method, driven, levels=evaluation_levels(driven), render_mode="rgb_array")
    if model is not None and hasattr(model, "predict"):
        controller: Any = _OneRow(BatchedPolicy(model, EVAL_BATCH), EVAL_BATCH, trial % EVAL_BATCH)
    else:
        controller = method.build_controller(driven) if model is None else model
    threads = torch.get_num_threads()
    torch.set_num_threads(TORCH_THREADS)
    try:
        return run_episodes(env, controller, 1, EVAL_SEED_BASE + trial, on_step=on_step)
    finally:
        torch.set_num_threads(threads)
        env.close()


def record_trial(method: Method, scenario: Scenario, model: Any, path: Path, trial: int = 0) -> Any:
    """Drive trial ``trial`` of the protocol on ``scenario`` again and write its camera, annotated, to the MP4
    ``path`` (see :func:`drive_trial`; ``path`` checked by the caller).

    :return: the trial's :class:`~lkbench.evaluation.Rollout`.
    """
    recorder = EpisodeRecorder(Path(path), fps=scenario.episode.policy_hz)
    rollout = drive_trial(method, scenario, model, recorder.on_step, trial)
    recorder.close()  # only a whole drive becomes the video
    return rollout
