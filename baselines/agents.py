"""Build, load and drive the models of the registry's methods.

Kept apart from :mod:`baselines.registry` so that listing methods imports no torch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from baselines.registry import Method, PPOSettings
from lkbench.scenario import Scenario
from lkbench.semantic import semantic_sensors
from lkbench.sensors.suite import ImageSensor, LidarSensor, PidSensor, Sensor

__all__ = ["build_model", "model_class", "policy_controller", "sensors_for"]


def sensors_for(scenario: Scenario, keys: Sequence[str]) -> list[Sensor]:
    """The sensors that produce observation ``keys`` (an empty list is allowed: the classical driver)."""
    makers: dict[str, Callable[[], list[Sensor]]] = {
        "image": lambda: [ImageSensor(scenario.camera.height_px, scenario.camera.width_px)],
        "lidar": lambda: [LidarSensor(scenario.lidar.beams)],
        "pid": lambda: [PidSensor()],
        "semantic": lambda: semantic_sensors(scenario),  # semantic and, with mirroring, semantic_mirror
    }
    unknown = [k for k in keys if k not in makers]
    if unknown:
        raise ValueError(f"observation keys {unknown} (allowed: {', '.join(makers)})")
    return [sensor for key in keys for sensor in makers[key]()]


def model_class(method: Method):
    """The stable-baselines3 class that saves and loads ``method``'s model."""
    if method.family == "ppo":
        from baselines.fuse_ppo import MirrorPPO

        return MirrorPPO
    if method.family == "vl-safe":
        from baselines.vl_safe import VLSafePPO

        return VLSafePPO
    if method.family == "ddpg":
        from stable_baselines3 import DDPG

        return DDPG
    raise ValueError(f"method {method.name} has no model (it does not train)")


def _ppo_kwargs(settings: PPOSettings) -> dict[str, Any]:
    """SB3 PPO keyword arguments: the PPO table's fields only (VL-SAFE's own go to its constructor)."""
    return settings.model_dump(include=set(PPOSettings.model_fields) - {"mirror"})


def build_model(method: Method, env, settings, seed: int, device: str, tensorboard_log: str | None, steps: int):
    """A fresh model of ``method`` on the vectorised ``env`` (threads: one per process, set by the caller)."""
    if method.family == "ppo":
        from baselines.fuse_ppo import MirrorPPO, policy_kwargs

        return MirrorPPO(
            "MultiInputPolicy",
            env,
            mirror=settings.mirror,
            policy_kwargs=policy_kwargs(),
            tensorboard_log=tensorboard_log,
            seed=seed,
            device=device,
            **_ppo_kwargs(settings),
        )
    if method.family == "vl-safe":
        from baselines.fuse_ppo import policy_kwargs
        from baselines.vl_safe import CostCriticPolicy, VLSafePPO

        scenario_d_crit = env.get_attr("scenario")[0].reward.d_crit_m
        return VLSafePPO(
            CostCriticPolicy,
            env,
            d_crit_m=scenario_d_crit,
            cost_gamma=settings.cost_gamma,
            lagrangian=settings.lagrangian,
            cost_limit=settings.cost_limit,
            lagrange_lr=settings.lagrange_lr,
            policy_kwargs=policy_kwargs(),
            tensorboard_log=tensorboard_log,
            seed=seed,
            device=device,
            **_ppo_kwargs(settings),
        )
    if method.family == "ddpg":
        from baselines.ddpg import build_ddpg

        return build_ddpg(env, settings, seed, device, tensorboard_log, steps)
    raise ValueError(f"method {method.name} does not train")


def policy_controller(model):
    """``act(obs, env)`` for evaluation: the model's deterministic action."""

    def act(obs, env) -> np.ndarray:
        with torch.no_grad():
            action, _ = model.predict(obs, deterministic=True)
        return action

    return act
