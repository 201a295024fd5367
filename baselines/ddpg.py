"""The DDPG baseline: stable-baselines3 DDPG on image + LiDAR with Gaussian exploration noise.

Two pieces of DrQ-v2 (Yarats et al. 2021), DDPG from pixels that trains, are settings here:

- ``encoder: critic``: actor and critic read one image encoder (the fused extractor) that only the
  critic's TD loss trains; the actor's loss reaches its own layers only. ``separate`` is
  stable-baselines3's default: actor and critic each train their own encoder with their own loss.
- ``action_noise_final_std``: the exploration noise's standard deviation falls linearly from
  ``action_noise_std`` to it over the run.
- ``n_steps``: n-step returns in the critic's target (:class:`NStepDictReplayBuffer`).

And one of lkbench's: ``pre_tanh_penalty`` adds the mean squared pre-tanh output to the actor's loss.
Deep in tanh's flat end (full lock, or a target speed of 0) moving the output barely moves the action
(``1 - tanh^2``), so the critic's gradient no longer brings it back, and where that gradient points
outwards (the critic extrapolating past the actions it has seen) Adam drives it further out; the
penalty pulls it back.

CAPS (``caps``, :mod:`baselines.caps`, ``encoder: critic`` only) adds its smoothness terms to the actor's
loss: the actor's actions on the batch's states against those on each one's own next state (not the
n-step target's; pairs whose step ended the episode left out) and on its noisy copy.

The replay buffer holds every observation twice (``obs`` and ``next_obs``); with camera images
that is most of a run's memory, so its size is capped by ``buffer_memory_gb`` unless given. A run
that is asked to stop saves it with its resume point (:meth:`NStepDictReplayBuffer.save_to`), so the
resumed run learns from the transitions the stopped one had gathered.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.td3.policies import Actor, MultiInputPolicy
from torch.nn import functional as F

from baselines.caps import CAPS, NO_CAPS, CAPSLog, TensorDict
from baselines.extractor import FUSED_ADAM, FusedExtractor
from baselines.precision import resolve_precision
from baselines.registry import DDPGSettings

__all__ = [
    "PixelDDPG",
    "build_ddpg",
    "replay_capacity",
    "CriticEncoderPolicy",
    "DecayingNormalNoise",
    "NStepDictReplayBuffer",
    "NStepReplaySamples",
]


def replay_capacity(observation_space: spaces.Dict, settings: DDPGSettings, steps: int) -> int:
    """Transitions the buffer keeps: all of the run's if they fit in ``buffer_memory_gb``."""
    if settings.buffer_size is not None:
        return settings.buffer_size
    bytes_per_obs = sum(
        int(np.prod(s.shape or ())) * np.dtype(s.dtype).itemsize for s in observation_space.spaces.values()
    )
    fits = int(settings.buffer_memory_gb * 2**30 // (2 * bytes_per_obs))
    return max(min(steps, fits), settings.batch_size)


class NStepReplaySamples(NamedTuple):
    """A batch of :class:`NStepDictReplayBuffer`: the fields of stable-baselines3's ``DictReplayBufferSamples``,
    then, with ``step_pairs``, each transition's own next step."""

    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    """The n-step target's: the observation after the last step that the return adds."""
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor
    step_next_observations: TensorDict | None = None
    """The observation after the transition's own step (None without ``step_pairs``)."""
    step_ends: th.Tensor | None = None
    """``(N,)`` 1 where the transition's step ended its episode, terminated or truncated (None without
    ``step_pairs``)."""


class NStepDictReplayBuffer(DictReplayBuffer):
    """A replay buffer of ``Dict`` observations whose samples carry n-step returns.

    A sampled transition at step t keeps its observation and action; its reward becomes
    ``sum_k gamma^k r_{t+k}`` over the steps k = 0..K-1 of the same episode (K <= ``n_steps``: fewer
    when the episode ends, is truncated, or the buffer holds nothing newer), its next observation and
    done flag are those of step t+K-1, and its ``discounts`` (the critic target's factor on the
    bootstrapped value) is ``gamma^K``; ``n_steps=1`` is the one-step replay of stable-baselines3's
    ``DictReplayBuffer``, which has n-step returns for array observations only.

    :param n_steps: the most rewards a return adds up.
    :param gamma: their discount (the learner's).
    :param step_pairs: samples also hold each transition's own next observation and whether its step ended
        the episode (:class:`NStepReplaySamples`; CAPS's temporal term).
    """

    def __init__(self, *args: Any, n_steps: int = 3, gamma: float = 0.99, step_pairs: bool = False, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.n_steps, self.gamma, self.step_pairs = n_steps, gamma, step_pairs

    _STEP_ARRAYS = ("actions", "rewards", "dones", "timeouts")

    def _arrays(self) -> dict[str, np.ndarray]:
        """Every array of the buffer by file name: observations, next observations and the per-step ones."""
        arrays = {f"obs.{key}": value for key, value in self.observations.items()}
        arrays |= {f"next_obs.{key}": value for key, value in self.next_observations.items()}
        return arrays | {name: getattr(self, name) for name in self._STEP_ARRAYS}

    def save_to(self, folder: Path) -> None:
        """Write the transitions held (the first ``pos`` rows, or all once full) to the new folder
        ``folder``: one uncompressed ``.npy`` per array (no copy of gigabytes of images in memory) and
        ``replay.json`` with the write position, last."""
        folder.mkdir(parents=True)
        rows = self.buffer_size if self.full else self.pos
        for name, array in self._arrays().items():
            np.save(folder / f"{name}.npy", array[:rows])
        meta = {"buffer_size": self.buffer_size, "n_envs": self.n_envs, "pos": self.pos, "full": self.full}
        (folder / "replay.json").write_text(json.dumps(meta), encoding="utf-8")

    def load_from(self, folder: Path) -> int:
        """Fill this (empty) buffer from a folder that :meth:`save_to` wrote; returns the transitions read.

        The saved run stopped inside an episode, so its newest step is marked as a time-out: it still
        bootstraps from its next observation, and no n-step return runs on into the first episode of
        the resumed run that is stored after it.
        """
        meta = json.loads((folder / "replay.json").read_text(encoding="utf-8"))
        if (meta["buffer_size"], meta["n_envs"]) != (self.buffer_size, self.n_envs):
            raise ValueError(
                f"{folder}: a replay buffer of {meta['buffer_size']} x {meta['n_envs']} transitions "
                f"(this run's holds {self.buffer_size} x {self.n_envs})"
            )
        rows = self.buffer_size if meta["full"] else meta["pos"]
        for name, array in self._arrays().items():
            array[:rows] = np.load(folder / f"{name}.npy", mmap_mode="r")
        self.pos, self.full = int(meta["pos"]), bool(meta["full"])
        if rows:
            newest = (self.pos - 1) % self.buffer_size
            self.dones[newest] = 1.0
            self.timeouts[newest] = 1.0
        return rows * self.n_envs

    def _observations(
        self, stored: dict[str, np.ndarray], rows: np.ndarray, envs: np.ndarray, env: VecNormalize | None
    ) -> dict[str, np.ndarray]:
        picked = {key: value[rows, envs] for key, value in stored.items()}
        # VecNormalize copies every observation even when it normalises only rewards: 12 % of an update.
        if env is None or not env.norm_obs:
            return picked
        return cast(dict[str, np.ndarray], self._normalize_obs(picked, env))

    def _get_samples(  # type: ignore[override]  # as stable-baselines3's own DictReplayBuffer
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> NStepReplaySamples:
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
        observations = self._observations(self.observations, batch_inds, envs, env)
        next_observations = self._observations(self.next_observations, final, envs, env)
        step_next_observations, step_ends = None, None
        if self.step_pairs:
            step_next = self._observations(self.next_observations, batch_inds, envs, env)
            step_next_observations = {k: self.to_torch(v) for k, v in step_next.items()}
            step_ends = self.to_torch(self.dones[batch_inds, envs])
        return NStepReplaySamples(
            observations={k: self.to_torch(v) for k, v in observations.items()},
            actions=self.to_torch(self.actions[batch_inds, envs]),
            next_observations={k: self.to_torch(v) for k, v in next_observations.items()},
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self.to_torch(returns.reshape(-1, 1).astype(np.float32)),
            discounts=self.to_torch((self.gamma ** (used_last + 1)).reshape(-1, 1).astype(np.float32)),
            step_next_observations=step_next_observations,
            step_ends=step_ends,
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
            self.critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]  # an Adam, as stable-baselines3 builds it
            **self.optimizer_kwargs,
        )
        self.actor = self.make_actor(features_extractor=self.critic.features_extractor)
        self.actor_target = self.make_actor(features_extractor=self.critic_target.features_extractor)
        self.actor_target.load_state_dict(self.actor.state_dict())
        own = [p for name, p in self.actor.named_parameters() if not name.startswith("features_extractor.")]
        self.actor.optimizer = self.optimizer_class(own, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        self.actor_target.set_training_mode(False)
        self.critic_target.set_training_mode(False)


class PixelDDPG(DDPG):
    """stable-baselines3 DDPG; with :class:`CriticEncoderPolicy`, DrQ-v2's update, which runs the shared
    encoder once on the observations and once (the target encoder) on the next observations per batch.

    stable-baselines3's TD3/DDPG update runs the encoder five times per batch (critic, target actor,
    target critic, actor, actor's critic) because its networks may each own one; with one shared
    encoder the critic's features serve the actor's loss too (detached), as in DrQ-v2. The actor's
    loss is measured on the features from before the critic's step, and soft updates move every target
    parameter once (the encoder with the critic's). Other policies train as stable-baselines3 does.

    :param pre_tanh_penalty: weight of the mean squared pre-tanh output in the actor's loss.
    :param caps: the CAPS terms added to the actor's loss (:mod:`baselines.caps`); off by default. The temporal
        term needs a :class:`NStepDictReplayBuffer` (made to keep ``step_pairs``).
    """

    def __init__(self, *args: Any, pre_tanh_penalty: float = 0.0, caps: CAPS = NO_CAPS, **kwargs: Any):
        self.pre_tanh_penalty = pre_tanh_penalty
        self.caps = caps
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        if self.caps.temporal:
            buffer_class = self.replay_buffer_class
            if buffer_class is None or not issubclass(buffer_class, NStepDictReplayBuffer):
                raise ValueError(
                    f"caps temporal term: replay_buffer_class {getattr(buffer_class, '__name__', None)} must "
                    "subclass NStepDictReplayBuffer (it keeps each transition's own next observation)"
                )
            self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "step_pairs": True}
        super()._setup_model()

    def _caps_states(self, batch: NStepReplaySamples) -> tuple[th.Tensor, TensorDict]:
        """The rows whose step did not end the episode, and the states CAPS compares the batch's with."""
        paired = th.zeros(len(batch.actions), dtype=th.bool, device=self.device)
        next_observations = None
        if self.caps.temporal:
            assert batch.step_ends is not None and batch.step_next_observations is not None  # step_pairs is set
            paired = batch.step_ends == 0
            next_observations = {key: obs[paired] for key, obs in batch.step_next_observations.items()}
        space = cast(spaces.Dict, self.observation_space)
        return paired, self.caps.compared_states(batch.observations, next_observations, space)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if not isinstance(self.policy, CriticEncoderPolicy):
            if self.pre_tanh_penalty:
                raise ValueError("pre_tanh_penalty needs encoder: critic")
            if self.caps.active:
                raise ValueError("caps needs encoder: critic")
            super().train(gradient_steps, batch_size)
            return
        policy = self.policy
        actor, critic, critic_target = policy.actor, policy.critic, policy.critic_target
        actor_own = [p for name, p in actor.named_parameters() if not name.startswith("features_extractor.")]
        target_own = [
            p for name, p in policy.actor_target.named_parameters() if not name.startswith("features_extractor.")
        ]
        policy.set_training_mode(True)
        self._update_learning_rate([actor.optimizer, critic.optimizer])
        actor_losses, critic_losses, pre_tanh_squares = [], [], []
        caps_log = CAPSLog()
        for _ in range(gradient_steps):
            self._n_updates += 1
            samples = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            batch = cast(NStepReplaySamples, samples)
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            features = critic.extract_features(batch.observations, critic.features_extractor)
            if self.caps.active:
                paired, compared = self._caps_states(batch)
                with th.no_grad():  # the actor reads the encoder detached, from before the critic's step
                    compared_features = critic.extract_features(compared, critic.features_extractor)
            with th.no_grad():
                next_features = critic_target.extract_features(
                    batch.next_observations, critic_target.features_extractor
                )
                next_actions = policy.actor_target.mu(next_features)
                next_q = critic_target.q_networks[0](th.cat([next_features, next_actions], dim=1))
                target_q = batch.rewards + (1 - batch.dones) * discounts * next_q
            q = critic.q_networks[0](th.cat([features, batch.actions], dim=1))
            critic_loss = F.mse_loss(q, target_q)
            critic.optimizer.zero_grad()
            critic_loss.backward()
            critic.optimizer.step()
            detached = features.detach()
            pre_tanh = actor.mu[:-1](detached)  # the actor's head ends in its tanh
            actions = th.tanh(pre_tanh)
            actor_q = critic.q_networks[0](th.cat([detached, actions], dim=1)).mean()
            actor_loss = self.pre_tanh_penalty * pre_tanh.pow(2).mean() - actor_q
            if self.caps.active:
                caps_loss = self.caps.loss(actions, paired, actor.mu(compared_features))
                caps_log.add(caps_loss)
                actor_loss = actor_loss + caps_loss.total
            actor.optimizer.zero_grad()
            actor_loss.backward()  # also leaves gradients on the critic's head: cleared by its next zero_grad
            actor.optimizer.step()
            polyak_update(critic.parameters(), critic_target.parameters(), self.tau)
            polyak_update(actor_own, target_own, self.tau)
            critic_losses.append(critic_loss.item())
            actor_losses.append(actor_loss.item())
            pre_tanh_squares.append(pre_tanh.detach().pow(2).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_loss", float(np.mean(actor_losses)))
        self.logger.record("train/critic_loss", float(np.mean(critic_losses)))
        self.logger.record("train/actor_pre_tanh_square", float(np.mean(pre_tanh_squares)))
        caps_log.record(self.logger)


def build_ddpg(
    env, settings: DDPGSettings, seed: int, device: str, tensorboard_log: str | None, steps: int
) -> PixelDDPG:
    """A DDPG model with the fused extractor (image and LiDAR branches) and [64, 64] heads."""
    action_dim = env.action_space.shape[0]
    final_std = (
        settings.action_noise_std if settings.action_noise_final_std is None else settings.action_noise_final_std
    )
    # One noise per environment (stable-baselines3 copies it for vectorised envs): each sees steps / n_envs calls.
    noise = DecayingNormalNoise(action_dim, settings.action_noise_std, final_std, steps // env.num_envs)
    return PixelDDPG(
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
        replay_buffer_class=NStepDictReplayBuffer,
        replay_buffer_kwargs={"n_steps": settings.n_steps, "gamma": settings.gamma},
        policy_kwargs={
            "features_extractor_class": FusedExtractor,
            "features_extractor_kwargs": {"precision": resolve_precision(settings.precision, device)},
            "net_arch": [64, 64],
            "optimizer_kwargs": FUSED_ADAM,
        },
        tensorboard_log=tensorboard_log,
        seed=seed,
        device=device,
        pre_tanh_penalty=settings.pre_tanh_penalty,
        caps=CAPS.from_settings(settings),
    )
