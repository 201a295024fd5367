"""The DDPG baseline: stable-baselines3 DDPG on image + LiDAR with Gaussian exploration noise.

Two pieces of DrQ-v2 (Yarats et al. 2021), DDPG from pixels that trains, are settings here:

- ``encoder: critic``: actor and critic read one image encoder (the fused extractor) that only the
  critic's TD loss trains; the actor's loss reaches its own layers only. ``separate`` is
  stable-baselines3's default: actor and critic each train their own encoder with their own loss.
- ``action_noise_final_std``: the exploration noise's standard deviation falls linearly from
  ``action_noise_std`` to it over the run.
- ``n_steps``: n-step returns in the critic's target (:class:`NStepDictReplayBuffer`).

The replay buffer holds every observation twice (``obs`` and ``next_obs``); with camera images
that is most of a run's memory, so its size is capped by ``buffer_memory_gb`` unless given.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.td3.policies import Actor, MultiInputPolicy

from baselines.extractor import FUSED_ADAM, FusedExtractor
from baselines.precision import resolve_precision
from baselines.registry import DDPGSettings

__all__ = ["build_ddpg", "replay_capacity", "CriticEncoderPolicy", "DecayingNormalNoise", "NStepDictReplayBuffer"]


def replay_capacity(observation_space: spaces.Dict, settings: DDPGSettings, steps: int) -> int:
    """Transitions the buffer keeps: all of the run's if they fit in ``buffer_memory_gb``."""
    if settings.buffer_size is not None:
        return settings.buffer_size
    bytes_per_obs = sum(
        int(np.prod(s.shape or ())) * np.dtype(s.dtype).itemsize for s in observation_space.spaces.values()
    )
    fits = int(settings.buffer_memory_gb * 2**30 // (2 * bytes_per_obs))
    return max(min(steps, fits), settings.batch_size)


class NStepDictReplayBuffer(DictReplayBuffer):
    """A replay buffer of ``Dict`` observations whose samples carry n-step returns.

    A sampled transition at step t keeps its observation and action; its reward becomes
    ``sum_k gamma^k r_{t+k}`` over the steps k = 0..K-1 of the same episode (K <= ``n_steps``: fewer
    when the episode ends, is truncated, or the buffer holds nothing newer), its next observation and
    done flag are those of step t+K-1, and its ``discounts`` (the critic target's factor on the
    bootstrapped value) is ``gamma^K``. stable-baselines3 has this for array observations only.

    :param n_steps: the most rewards a return adds up.
    :param gamma: their discount (the learner's).
    """

    def __init__(self, *args: Any, n_steps: int = 3, gamma: float = 0.99, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.n_steps, self.gamma = n_steps, gamma

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> DictReplayBufferSamples:
        envs = np.random.randint(0, self.n_envs, size=len(batch_inds))
        offsets = np.arange(self.n_steps)
        rows = (batch_inds[:, None] + offsets) % self.buffer_size  # (batch, n_steps)
        columns = envs[:, None]
        ends = self.dones[rows, columns].astype(bool) | self.timeouts[rows, columns].astype(bool)
        ends |= rows == (self.pos - 1) % self.buffer_size  # nothing after the newest step yet
        used_last = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)
        used = offsets[None, :] <= used_last[:, None]
        rewards = self._normalize_reward(self.rewards[rows, columns], env)
        returns = (rewards * self.gamma**offsets * used).sum(axis=1)
        final = rows[np.arange(len(rows)), used_last]
        # A truncated (timed-out) episode still bootstraps, as in stable-baselines3's own buffers.
        dones = self.dones[final, envs] * (1 - self.timeouts[final, envs])
        observations = self._normalize_obs({k: v[batch_inds, envs] for k, v in self.observations.items()}, env)
        next_observations = self._normalize_obs({k: v[final, envs] for k, v in self.next_observations.items()}, env)
        return DictReplayBufferSamples(
            observations={k: self.to_torch(v) for k, v in observations.items()},
            actions=self.to_torch(self.actions[batch_inds, envs]),
            next_observations={k: self.to_torch(v) for k, v in next_observations.items()},
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self.to_torch(returns.reshape(-1, 1).astype(np.float32)),
            discounts=self.to_torch((self.gamma ** (used_last + 1)).reshape(-1, 1).astype(np.float32)),
        )


class DecayingNormalNoise(ActionNoise):
    """Gaussian action noise whose standard deviation falls linearly from ``start_std`` to ``end_std``
    over ``steps`` calls (one per environment step), then stays at ``end_std``.

    :param action_dim: size of the action.
    :param start_std: standard deviation at the first step (in the normalised action).
    :param end_std: standard deviation from step ``steps`` on.
    :param steps: calls over which it falls.
    """

    def __init__(self, action_dim: int, start_std: float, end_std: float, steps: int):
        super().__init__()
        self.action_dim, self.start_std, self.end_std, self.steps = action_dim, start_std, end_std, max(steps, 1)
        self.calls = 0

    @property
    def std(self) -> float:
        """The standard deviation of the next draw."""
        done = min(self.calls / self.steps, 1.0)
        return self.start_std + done * (self.end_std - self.start_std)

    def __call__(self) -> np.ndarray:
        noise = np.random.normal(0.0, self.std, self.action_dim).astype(np.float32)
        self.calls += 1
        return noise


class _DetachedEncoderActor(Actor):
    """An actor whose loss does not reach the encoder it reads (the critic trains it)."""

    def forward(self, obs: th.Tensor) -> th.Tensor:
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.mu(features)


class CriticEncoderPolicy(MultiInputPolicy):
    """TD3/DDPG policy whose actor and critic share one encoder, trained by the critic's loss only (DrQ-v2).

    stable-baselines3's own ``share_features_extractor=True`` does the opposite (the actor trains the
    shared encoder, the critic's features are detached). Here the critic (built with
    ``share_features_extractor=False`` so that its features keep their gradient) owns the encoder and
    its optimiser steps it; the actor's optimiser holds the actor's own layers only. The targets share
    the target encoder likewise, so soft updates move it twice per step (an effective rate of 2 tau,
    as in stable-baselines3's shared variant).
    """

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return _DetachedEncoderActor(**actor_kwargs).to(self.device)

    def _build(self, lr_schedule) -> None:
        self.critic = self.make_critic(features_extractor=None)
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.actor = self.make_actor(features_extractor=self.critic.features_extractor)
        self.actor_target = self.make_actor(features_extractor=self.critic_target.features_extractor)
        self.actor_target.load_state_dict(self.actor.state_dict())
        own = [p for name, p in self.actor.named_parameters() if not name.startswith("features_extractor.")]
        self.actor.optimizer = self.optimizer_class(own, lr=lr_schedule(1), **self.optimizer_kwargs)
        self.actor_target.set_training_mode(False)
        self.critic_target.set_training_mode(False)


def build_ddpg(env, settings: DDPGSettings, seed: int, device: str, tensorboard_log: str | None, steps: int) -> DDPG:
    """A DDPG model with the fused extractor (image and LiDAR branches) and [64, 64] heads."""
    action_dim = env.action_space.shape[0]
    final_std = (
        settings.action_noise_std if settings.action_noise_final_std is None else settings.action_noise_final_std
    )
    # One noise per environment (stable-baselines3 copies it for vectorised envs): each sees steps / n_envs calls.
    noise = DecayingNormalNoise(action_dim, settings.action_noise_std, final_std, steps // env.num_envs)
    return DDPG(
        CriticEncoderPolicy if settings.encoder == "critic" else "MultiInputPolicy",
        env,
        learning_rate=settings.learning_rate,
        buffer_size=replay_capacity(env.observation_space, settings, steps),
        learning_starts=settings.learning_starts,
        batch_size=settings.batch_size,
        tau=settings.tau,
        gamma=settings.gamma,
        train_freq=settings.train_freq,
        gradient_steps=settings.gradient_steps,
        action_noise=noise,
        replay_buffer_class=NStepDictReplayBuffer if settings.n_steps > 1 else None,
        replay_buffer_kwargs={"n_steps": settings.n_steps, "gamma": settings.gamma} if settings.n_steps > 1 else None,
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
