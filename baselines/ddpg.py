"""The DDPG baseline: stable-baselines3 DDPG on image + LiDAR with Gaussian exploration noise.

The replay buffer holds every observation twice (``obs`` and ``next_obs``); with camera images
that is most of a run's memory, so its size is capped by ``buffer_memory_gb`` unless given.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import NormalActionNoise

from baselines.extractor import FUSED_ADAM, FusedExtractor
from baselines.precision import resolve_precision
from baselines.registry import DDPGSettings

__all__ = ["build_ddpg", "replay_capacity"]


def replay_capacity(observation_space: spaces.Dict, settings: DDPGSettings, steps: int) -> int:
    """Transitions the buffer keeps: all of the run's if they fit in ``buffer_memory_gb``."""
    if settings.buffer_size is not None:
        return settings.buffer_size
    bytes_per_obs = sum(
        int(np.prod(s.shape or ())) * np.dtype(s.dtype).itemsize for s in observation_space.spaces.values()
    )
    fits = int(settings.buffer_memory_gb * 2**30 // (2 * bytes_per_obs))
    return max(min(steps, fits), settings.batch_size)


def build_ddpg(env, settings: DDPGSettings, seed: int, device: str, tensorboard_log: str | None, steps: int) -> DDPG:
    """A DDPG model with the fused extractor (image and LiDAR branches) and [64, 64] heads."""
    action_dim = env.action_space.shape[0]
    return DDPG(
        "MultiInputPolicy",
        env,
        learning_rate=settings.learning_rate,
        buffer_size=replay_capacity(env.observation_space, settings, steps),
        learning_starts=settings.learning_starts,
        batch_size=settings.batch_size,
        tau=settings.tau,
        gamma=settings.gamma,
        train_freq=settings.train_freq,
        gradient_steps=settings.gradient_steps,
        action_noise=NormalActionNoise(np.zeros(action_dim), settings.action_noise_std * np.ones(action_dim)),
        policy_kwargs={
            "features_extractor_class": FusedExtractor,
            "features_extractor_kwargs": {"precision": resolve_precision(settings.precision, device)},
            "net_arch": [64, 64],
            "optimizer_kwargs": FUSED_ADAM,
        },
        tensorboard_log=tensorboard_log,
        seed=seed,
        device=device,
    )
