"""BLIP-FusePPO's learner: PPO over the fused extractor, with mirror augmentation done right.

The authors' code mirrored by running an extra environment "phase" that ignored the agent's action.
Here the mirrored data is made inside the training data:
after each rollout, every collected transition ``(s, a)`` gets a twin ``(mirror(s), mirror(a))``
(:mod:`baselines.augmentation`). Lane keeping is left-right symmetric, so the twin's reward, and
hence its GAE advantage and lambda-return, are those of the original. The twin's old
log-probability and value are computed by the current policy before the update, so its PPO ratio
starts at 1 like everyone else's. PPO's epochs then run over the doubled batch.

Gradient steps: the minibatch size stays the paper's (64), so each epoch makes **twice** the
gradient steps of plain PPO over the same rollout (2 * n_steps * n_envs / batch_size), and an
update costs about twice as much compute. Keeping the minibatch keeps the gradient noise and the
learning-rate behaviour of the paper's table, and each twin is a valid sample of the symmetric
task (correlated with its original). To keep plain PPO's number of steps, pass ``batch_size=128``.

CAPS (``caps``, :mod:`baselines.caps`) adds its smoothness terms to the update, the twins' consecutive
steps paired like the originals'.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from baselines.augmentation import mirror_action, mirror_observation
from baselines.caps import CAPS, NO_CAPS, CAPSRolloutBuffer, caps_minibatches
from baselines.extractor import FUSED_ADAM, FusedExtractor
from baselines.registry import MIRROR_PPO, NOT_PPO_ARGUMENTS, PPOSettings

__all__ = ["MirrorPPO", "MirroredDictRolloutBuffer", "PAPER_PPO_SETTINGS", "policy_kwargs"]

PAPER_PPO_SETTINGS: dict[str, Any] = PPOSettings(**MIRROR_PPO.original_settings()).model_dump(
    exclude=set(NOT_PPO_ARGUMENTS)
)
"""The paper's PPO table, as keyword arguments of :class:`MirrorPPO` / SB3's ``PPO``."""


def policy_kwargs(**extractor_kwargs: Any) -> dict[str, Any]:
    """``policy_kwargs`` of the authors' network: the fused extractor, then [64, 64] policy and value heads.

    The optimiser is SB3's PPO default (Adam, eps 1e-5) in torch's fused form: one kernel for all
    parameters instead of ~10 per tensor, 4x faster on the CPU (:data:`FUSED_ADAM`).

    :param extractor_kwargs: passed to :class:`~baselines.extractor.FusedExtractor` (e.g. ``ignored_keys``).
    """
    return {
        "features_extractor_class": FusedExtractor,
        "features_extractor_kwargs": extractor_kwargs,
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
        "optimizer_kwargs": {"eps": 1e-5, **FUSED_ADAM},
    }


class MirroredDictRolloutBuffer(CAPSRolloutBuffer):
    """A ``DictRolloutBuffer`` that can append the mirrored twin of every collected transition.

    Collection fills ``rollout_size`` = n_steps rows per env as usual. :meth:`add_mirrored_twins`
    then appends ``rollout_size`` mirrored rows along the step axis, so every array becomes
    ``(2 * n_steps, n_envs, ...)`` and ``buffer_size`` doubles (rows ``[n_steps:]`` are the twins
    of rows ``[:n_steps]``); :meth:`get` then serves minibatches over both. :meth:`reset` (called at
    the start of every rollout) shrinks it back.

    Parameters are those of ``DictRolloutBuffer``; ``buffer_size`` is the number of collected steps per env.
    As a :class:`~baselines.caps.CAPSRolloutBuffer` it pairs consecutive steps within each half (originals, twins).
    """

    def __init__(self, buffer_size: int, *args: Any, **kwargs: Any):
        self.rollout_size = buffer_size
        super().__init__(buffer_size, *args, **kwargs)

    @property
    def segment_steps(self) -> int:
        """The collected steps per env: the originals' rows, then their twins'."""
        return self.rollout_size

    @property
    def has_twins(self) -> bool:
        """Whether the mirrored twins have been appended since the last reset."""
        return self.buffer_size == 2 * self.rollout_size

    def reset(self) -> None:
        self.buffer_size = self.rollout_size
        super().reset()

    def add_mirrored_twins(self, policy: ActorCriticPolicy, chunk_size: int = 256) -> None:
        """Append the mirror image of every collected transition, scored by ``policy``.

        A twin shares its original's advantage and return; its action is the mirrored action;
        its old value and log-probability are the policy's on the mirrored pair (evaluated without
        gradients in chunks of ``chunk_size`` transitions to bound memory with images).
        Must be called once, on a full buffer whose returns and advantages are computed, before
        :meth:`get`.
        """
        if not self.full or self.generator_ready or self.has_twins:
            raise RuntimeError(
                "add_mirrored_twins: needs a full rollout (returns and advantages computed) that is not "
                "yet mirrored nor handed out by get()"
            )
        steps, envs = self.rollout_size, self.n_envs
        # (n_steps, n_envs, ...) -> (n_steps * n_envs, ...) for the policy, and back.
        flat_obs = {key: obs.reshape(steps * envs, *obs.shape[2:]) for key, obs in self.observations.items()}
        twin_obs = mirror_observation(flat_obs, batch=True)
        twin_actions = mirror_action(self.actions.reshape(steps * envs, self.action_dim))
        twin_values, twin_log_probs = self._evaluate(policy, twin_obs, twin_actions, chunk_size)

        def with_twins(original: np.ndarray, twin: np.ndarray) -> np.ndarray:
            return np.concatenate([original, twin.reshape(original.shape)], axis=0)

        self.observations = {key: with_twins(obs, twin_obs[key]) for key, obs in self.observations.items()}
        self.actions = with_twins(self.actions, twin_actions)
        self.values = with_twins(self.values, twin_values)
        self.log_probs = with_twins(self.log_probs, twin_log_probs)
        self.episode_starts = with_twins(self.episode_starts, self.episode_starts)
        # The task is left-right symmetric: a twin earns what its original earned.
        self.rewards = with_twins(self.rewards, self.rewards)
        self.advantages = with_twins(self.advantages, self.advantages)
        self.returns = with_twins(self.returns, self.returns)
        self.buffer_size = 2 * self.rollout_size

    def _evaluate(
        self, policy: ActorCriticPolicy, obs: dict[str, np.ndarray], actions: np.ndarray, chunk_size: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Values ``(N,)`` and log-probabilities ``(N,)`` of ``policy`` for N (observation, action) pairs."""
        values, log_probs = [], []
        with th.no_grad():
            for start in range(0, len(actions), chunk_size):
                chunk = slice(start, start + chunk_size)
                obs_tensor = obs_as_tensor({key: value[chunk] for key, value in obs.items()}, self.device)
                value, log_prob, _ = policy.evaluate_actions(
                    obs_tensor, th.as_tensor(actions[chunk], device=self.device)
                )
                values.append(value.flatten().cpu().numpy())
                log_probs.append(log_prob.flatten().cpu().numpy())
        return np.concatenate(values), np.concatenate(log_probs)


class MirrorPPO(PPO):
    """Stable-baselines3 PPO whose training data holds the mirrored twin of every collected transition.

    :param policy: as for ``PPO``; ``"MultiInputPolicy"`` with :func:`policy_kwargs` is the paper's.
    :param env: an environment with a ``Dict`` observation (keys as in
        :func:`~baselines.augmentation.mirror_observation`) and ``Box`` ``[steering, speed]`` actions.
    :param mirror: append mirrored twins after every rollout (the module doc says how); ``False``
        gives plain PPO (SB3's own rollout buffer, identical updates).
    :param caps: the CAPS terms added to the policy loss (:mod:`baselines.caps`); off by default.
    :param kwargs: any other ``PPO`` argument; :data:`PAPER_PPO_SETTINGS` holds the paper's values.
        A custom ``rollout_buffer_class`` must subclass :class:`MirroredDictRolloutBuffer` when
        ``mirror`` is on, and :class:`~baselines.caps.CAPSRolloutBuffer` when a CAPS term is.
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: Any,
        *,
        mirror: bool = True,
        caps: CAPS = NO_CAPS,
        **kwargs: Any,
    ):
        self.mirror = mirror
        self.caps = caps
        if kwargs.get("rollout_buffer_class") is None:
            if mirror:
                kwargs["rollout_buffer_class"] = MirroredDictRolloutBuffer
            elif caps.active:
                kwargs["rollout_buffer_class"] = CAPSRolloutBuffer
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        if self.mirror:
            if not isinstance(self.observation_space, spaces.Dict):
                raise ValueError(
                    f"MirrorPPO(mirror=True): needs a Dict observation space, got {self.observation_space}"
                )
            if not isinstance(self.action_space, spaces.Box) or self.action_space.shape != (2,):
                raise ValueError(
                    "MirrorPPO(mirror=True): needs Box [steering, speed] actions of shape (2,), "
                    f"got {self.action_space}"
                )
            buffer_class = self.rollout_buffer_class
            if buffer_class is None or not issubclass(buffer_class, MirroredDictRolloutBuffer):
                raise ValueError(
                    f"MirrorPPO(mirror=True): rollout_buffer_class {getattr(buffer_class, '__name__', None)} "
                    "must subclass MirroredDictRolloutBuffer"
                )
        super()._setup_model()

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """PPO's rollout, then (with ``mirror``) the mirrored twins scored by the policy that collected it."""
        complete = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        if complete and self.mirror:
            # _setup_model made sure the buffer is a MirroredDictRolloutBuffer.
            cast(MirroredDictRolloutBuffer, rollout_buffer).add_mirrored_twins(self.policy, chunk_size=self.batch_size)
        return complete

    def train(self) -> None:
        """stable-baselines3's PPO update, with the CAPS terms when they are on."""
        with caps_minibatches(self.rollout_buffer, self.policy, self.caps, self.logger):
            super().train()
