"""The learners' model builders (named by the registry's rows), observation sensors and the evaluation driver.

Kept apart from :mod:`baselines.registry` so that listing methods imports no torch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from baselines.caps import CAPS
from baselines.ddpg import NStepDictReplayBuffer
from baselines.ddpg import build_ddpg as build
from baselines.fuse_ppo import MirrorPPO, policy_kwargs
from baselines.precision import resolve_precision
from baselines.registry import NOT_PPO_ARGUMENTS, LearnerSettings, PPOSettings
from baselines.vl_safe import CostCriticPolicy, VLSafePPO
from lkbench.scenario import Scenario
from lkbench.semantic import semantic_sensors
from lkbench.sensors.suite import ImageSensor, LidarSensor, PidSensor, Sensor

__all__ = [
    "training_env",
    "build_mirror_ppo",
    "build_vl_safe",
    "build_ddpg",
    "BatchedPolicy",
    "sensors_for",
    "save_replay",
    "load_replay",
]


def sensors_for(scenario: Scenario, keys: Sequence[str]) -> list[Sensor]:
    """The sensors that produce observation ``keys`` (an empty list is allowed: the classical driver)."""
    makers: dict[str, Callable[[], list[Sensor]]] = {
        "image": lambda: [ImageSensor(scenario.camera.height_px, scenario.camera.width_px)],
        "lidar": lambda: [LidarSensor(scenario.lidar.beams)],
        "pid": lambda: [PidSensor(scenario.pid.speed_target_kmh)],
        "semantic": lambda: semantic_sensors(scenario),  # semantic and, with mirroring, semantic_mirror
    }
    unknown = [k for k in keys if k not in makers]
    if unknown:
        raise ValueError(f"observation keys {unknown} (allowed: {', '.join(makers)})")
    return [sensor for key in keys for sensor in makers[key]()]


def training_env(vec_env: VecEnv, settings: LearnerSettings, normalizer: Path | None = None) -> VecEnv:
    """The vectorised environment a learner trains on: ``vec_env`` itself, or with ``normalize_reward``
    stable-baselines3's ``VecNormalize`` over its rewards only (observations untouched), its running
    statistics read from ``normalizer`` when resuming."""
    if not settings.normalize_reward:
        return vec_env
    if normalizer is not None and normalizer.is_file():
        return VecNormalize.load(str(normalizer), vec_env)
    return VecNormalize(vec_env, norm_obs=False, norm_reward=True, gamma=settings.gamma)


def _ppo_kwargs(settings: PPOSettings) -> dict[str, Any]:
    """SB3 PPO keyword arguments: the PPO table's fields only (VL-SAFE's own go to its constructor)."""
    kwargs = settings.model_dump(include=set(PPOSettings.model_fields) - NOT_PPO_ARGUMENTS)
    if settings.learning_rate_schedule == "linear":
        kwargs["learning_rate"] = LinearSchedule(settings.learning_rate, 0.0, 1.0)
    return kwargs


def _ppo_family_kwargs(settings: PPOSettings, seed: int, device: str, tensorboard_log: str | None) -> dict[str, Any]:
    """What every PPO-family model is built with: the fused extractor, the PPO table, CAPS, seed and device."""
    return {
        "policy_kwargs": {
            **policy_kwargs(precision=resolve_precision(settings.precision, device)),
            "log_std_init": settings.log_std_init,
        },
        "caps": CAPS.from_settings(settings),
        "tensorboard_log": tensorboard_log,
        "seed": seed,
        "device": device,
        **_ppo_kwargs(settings),
    }


def build_mirror_ppo(env, settings, seed: int, device: str, tensorboard_log: str | None, steps: int):
    """BLIP-FusePPO and its ablations: MirrorPPO over the fused extractor."""
    return MirrorPPO(
        "MultiInputPolicy",
        env,
        mirror=settings.mirror,
        **_ppo_family_kwargs(settings, seed, device, tensorboard_log),
    )


def build_vl_safe(env, settings, seed: int, device: str, tensorboard_log: str | None, steps: int):
    """VL-SAFE-style PPO with a cost critic; its critical LiDAR distance is the scenario reward's."""
    return VLSafePPO(
        CostCriticPolicy,
        env,
        d_crit_m=env.get_attr("scenario")[0].reward.d_crit_m,
        cost_gamma=settings.cost_gamma,
        lagrangian=settings.lagrangian,
        cost_limit=settings.cost_limit,
        lagrange_lr=settings.lagrange_lr,
        **_ppo_family_kwargs(settings, seed, device, tensorboard_log),
    )


def build_ddpg(env, settings, seed: int, device: str, tensorboard_log: str | None, steps: int):
    """stable-baselines3 DDPG over the fused extractor (see :mod:`baselines.ddpg`)."""
    return build(env, settings, seed, device, tensorboard_log, steps)


def save_replay(model, folder: Path) -> bool:
    """Write ``model``'s replay buffer to the new folder ``folder``; False (nothing written) for a
    learner without one (the PPO family learns from its current rollout only)."""
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, NStepDictReplayBuffer):
        return False
    buffer.save_to(folder)
    return True


def load_replay(model, folder: Path | None) -> int | None:
    """Fill ``model``'s replay buffer from ``folder`` (:func:`save_replay`'s; None: there is none to
    read); the transitions read, 0 when there are none, None for a learner without a replay buffer."""
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, NStepDictReplayBuffer):
        return None
    return buffer.load_from(folder) if folder is not None and folder.is_dir() else 0


class BatchedPolicy:
    """A model's deterministic actions, always computed on a batch of exactly ``width`` rows.

    A forward's numbers depend on the batch shape (a batch of 1 and a batch of 16 differ by ~1e-9
    in fp32), so every forward of an evaluation has the same width, whether one trial drives or
    ``width`` drive in lockstep (:func:`~lkbench.evaluation.run_trials_batched`).

    :param model: a stable-baselines3 model (PPO family, VL-SAFE, DDPG).
    :param width: rows of every forward.
    """

    def __init__(self, model, width: int):
        self.model, self.width = model, width

    def __call__(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """``width`` observations (one row each) -> ``(width, action_dim)`` deterministic actions."""
        with torch.no_grad():
            actions, _ = self.model.predict(batch, deterministic=True)
        return actions
