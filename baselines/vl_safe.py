"""A VL-SAFE-style safety-gated PPO agent.

VL-SAFE (Qu et al., 2025) learns a world model offline and improves the policy with the weights
``p(s) exp(b1 A_r) + (1 - p(s)) exp(-b2 A_c)``, where p(s) is a VLM's judgement that the scene is
safe. This agent keeps the gate and drops the rest (no world model, no imagination, online):

* PPO with two critics on one trunk: a reward critic V_r and a cost critic V_c.
* The rollout also stores the safety-event cost c_t (1 on a collision, a lane departure, or a
  LiDAR minimum under the reward's critical distance, else 0) and the VLM safety score p_t
  (``info['safety_p']`` from the scene's safety scorer).
* Both advantages come from GAE; the clipped surrogate uses
  ``A = (p norm(A_r) - (1 - p + lam) norm(A_c)) / (1 + lam)``, where ``norm`` standardises over
  the rollout and ``lam`` is an optional Lagrange multiplier (PPO-Lagrangian) raised while the
  mean episode cost exceeds ``cost_limit``; without it ``lam = 0``.
* CAPS (``caps``, :mod:`baselines.caps`) adds its smoothness terms to the policy loss, as for the PPO family.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import NamedTuple, cast

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.utils import explained_variance
from torch import nn
from torch.nn import functional as F

from baselines.caps import CAPS, NO_CAPS, CAPSRolloutBuffer, caps_minibatches
from lkbench.termination import SAFETY_EVENTS

__all__ = ["VLSafePPO", "CostCriticPolicy", "SafetyRolloutBuffer", "gated_advantage", "safety_cost", "gae"]


def safety_cost(info: dict, d_crit_m: float) -> float:
    """1.0 on a safety event of this step (collision, lane departure, LiDAR under ``d_crit_m``), else 0.0."""
    event = info.get("end_reason") in SAFETY_EVENTS
    return float(event or info["lidar_min_m"] < d_crit_m)


def gated_advantage(
    adv_reward: np.ndarray, adv_cost: np.ndarray, p_safe: np.ndarray, lagrange: float = 0.0
) -> np.ndarray:
    """``(p norm(A_r) - (1 - p + lagrange) norm(A_c)) / (1 + lagrange)``, norm over the whole rollout."""

    def norm(x: np.ndarray) -> np.ndarray:
        return (x - x.mean()) / (x.std() + 1e-8)

    return (p_safe * norm(adv_reward) - (1.0 - p_safe + lagrange) * norm(adv_cost)) / (1.0 + lagrange)


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    episode_starts: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns for (T, n_envs) arrays (SB3's buffer layout)."""
    advantages = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1], dtype=rewards.dtype)
    for t in reversed(range(len(rewards))):
        if t == len(rewards) - 1:
            not_done, next_values = 1.0 - last_dones, last_values
        else:
            not_done, next_values = 1.0 - episode_starts[t + 1], values[t + 1]
        delta = rewards[t] + gamma * next_values * not_done - values[t]
        running = delta + gamma * lam * not_done * running
        advantages[t] = running
    return advantages, advantages + values


class CostCriticPolicy(MultiInputActorCriticPolicy):
    """SB3's multi-input actor-critic with a second value head, the cost critic, on the critic trunk."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.cost_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        # The parent built its optimiser before the cost head existed.
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _latents(self, obs):
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        pi_features, vf_features = features
        return self.mlp_extractor.forward_actor(pi_features), self.mlp_extractor.forward_critic(vf_features)

    def predict_costs(self, obs) -> th.Tensor:
        """V_c(s), shape (batch, 1)."""
        _, latent_vf = self._latents(obs)
        return self.cost_net(latent_vf)

    def evaluate_with_cost(self, obs, actions):
        """V_r, V_c, log pi(a|s) and the entropy in one forward pass."""
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._get_action_dist_from_latent(latent_pi)
        return (
            self.value_net(latent_vf),
            self.cost_net(latent_vf),
            distribution.log_prob(actions),
            distribution.entropy(),
        )


class SafetySamples(NamedTuple):
    observations: dict
    actions: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    cost_returns: th.Tensor


class SafetyRolloutBuffer(CAPSRolloutBuffer):
    """A rollout buffer that also keeps each step's cost and safety score, and the cost returns."""

    def reset(self) -> None:
        super().reset()
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.safety_p = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.cost_returns = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.staged_cost = np.zeros(self.n_envs, dtype=np.float32)
        self.staged_p = np.ones(self.n_envs, dtype=np.float32)

    def add(self, *args, **kwargs) -> None:
        # The model stages this step's cost and score before SB3 calls add().
        self.costs[self.pos] = self.staged_cost
        self.safety_p[self.pos] = self.staged_p
        super().add(*args, **kwargs)

    def get(self, batch_size: int | None = None) -> Generator[SafetySamples, None, None]:  # type: ignore[override]
        if not self.generator_ready:
            self.cost_returns = self.swap_and_flatten(self.cost_returns)
        return cast(Generator[SafetySamples, None, None], super().get(batch_size))

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> SafetySamples:  # type: ignore[override]
        base = super()._get_samples(batch_inds, env)
        return SafetySamples(
            base.observations,
            base.actions,
            base.old_log_prob,
            base.advantages,
            base.returns,
            self.to_torch(self.cost_returns[batch_inds].flatten()),
        )


class VLSafePPO(PPO):
    """PPO with a cost critic and the safety-gated advantage (see the module docstring).

    :param d_crit_m: LiDAR distance under which a step counts as a safety event.
    :param cost_gamma: discount of the cost returns.
    :param lagrangian: adapt the multiplier ``lam`` to keep the mean episode cost under ``cost_limit``.
    :param lagrange_lr: step size of the multiplier per update.
    :param caps: the CAPS terms added to the policy loss (:mod:`baselines.caps`); off by default.
    """

    def __init__(
        self,
        *args,
        d_crit_m: float = 2.8,
        cost_gamma: float = 0.99,
        lagrangian: bool = False,
        cost_limit: float = 1.0,
        lagrange_lr: float = 0.05,
        caps: CAPS = NO_CAPS,
        **kwargs,
    ):
        kwargs["rollout_buffer_class"] = SafetyRolloutBuffer
        self.caps = caps
        self.d_crit_m = d_crit_m
        self.cost_gamma = cost_gamma
        self.lagrangian = lagrangian
        self.cost_limit = cost_limit
        self.lagrange_lr = lagrange_lr
        self.lagrange = 0.0
        self._episode_costs: list[float] = []
        self._running_cost: np.ndarray | None = None
        super().__init__(*args, **kwargs)

    def _update_info_buffer(self, infos: list[dict], dones: np.ndarray | None = None) -> None:
        """Called by SB3 once per step, before the buffer's add(): stage that step's cost and score."""
        super()._update_info_buffer(infos, dones)
        if "safety_p" not in infos[0]:
            raise ValueError("vl-safe needs info['safety_p']: enable a safety scorer (semantic.safety_scorer)")
        costs = np.array([safety_cost(info, self.d_crit_m) for info in infos], dtype=np.float32)
        if self._running_cost is None:
            self._running_cost = np.zeros(len(infos))
        self._running_cost += costs
        for i, done in enumerate(dones if dones is not None else []):
            if done:
                self._episode_costs.append(float(self._running_cost[i]))
                self._running_cost[i] = 0.0
        self._buffer.staged_cost = costs
        self._buffer.staged_p = np.array([info["safety_p"] for info in infos], dtype=np.float32)

    @property
    def _buffer(self) -> SafetyRolloutBuffer:
        """The rollout buffer as the class it is built with (SB3 types it as the base class)."""
        return cast(SafetyRolloutBuffer, self.rollout_buffer)

    @property
    def _cost_policy(self) -> CostCriticPolicy:
        return cast(CostCriticPolicy, self.policy)

    def _cost_values(self, observations: dict) -> np.ndarray:
        """V_c over (T, n_envs, ...) observations of the buffer, as (T, n_envs)."""
        T, n = self._buffer.buffer_size, self._buffer.n_envs
        flat = {k: self._buffer.to_torch(v.reshape((T * n, *v.shape[2:]))) for k, v in observations.items()}
        with th.no_grad():
            return self._cost_policy.predict_costs(flat).cpu().numpy().reshape(T, n)

    def _gate_advantages(self) -> None:
        buffer = self._buffer
        cost_values = self._cost_values(buffer.observations)
        last_obs = {k: th.as_tensor(v, device=self.device) for k, v in cast(dict, self._last_obs).items()}
        with th.no_grad():
            last_cost_values = self._cost_policy.predict_costs(last_obs).cpu().numpy().flatten()
        cost_adv, buffer.cost_returns = gae(
            buffer.costs,
            cost_values,
            last_cost_values,
            buffer.episode_starts,
            cast(np.ndarray, self._last_episode_starts).astype(np.float32),
            self.cost_gamma,
            self.gae_lambda,
        )
        if self.lagrangian and self._episode_costs:
            mean_cost = float(np.mean(self._episode_costs))
            self.lagrange = max(0.0, self.lagrange + self.lagrange_lr * (mean_cost - self.cost_limit))
            self.logger.record("safety/mean_episode_cost", mean_cost)
            self._episode_costs = []
        buffer.advantages = gated_advantage(buffer.advantages, cost_adv, buffer.safety_p, self.lagrange).astype(
            np.float32
        )
        self.logger.record("safety/lagrange", self.lagrange)
        self.logger.record("safety/mean_p", float(buffer.safety_p.mean()))
        self.logger.record("safety/cost_rate", float(buffer.costs.mean()))

    def train(self) -> None:
        """Gate the advantages, then the clipped-surrogate epochs with both critics regressed (and CAPS when on)."""
        with caps_minibatches(self._buffer, self.policy, self.caps, self.logger):  # CAPS rides on batch.advantages
            self._update()

    def _update(self) -> None:
        self._gate_advantages()
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]  # a schedule by now
        losses: dict[str, list[float]] = {"policy": [], "value": [], "cost_value": [], "entropy": []}
        kl_divergences: list[float] = []
        for _ in range(self.n_epochs):
            stop = False
            for batch in self._buffer.get(self.batch_size):
                values, cost_values, log_prob, entropy = self._cost_policy.evaluate_with_cost(
                    batch.observations, batch.actions
                )
                log_ratio = log_prob - batch.old_log_prob
                with th.no_grad():
                    # Schulman's estimator, as SB3's PPO computes it; the same early stop with target_kl.
                    kl_divergences.append(th.mean((th.exp(log_ratio) - 1) - log_ratio).item())
                if self.target_kl is not None and kl_divergences[-1] > 1.5 * self.target_kl:
                    stop = True
                    break
                ratio = th.exp(log_ratio)
                surrogate = th.min(
                    batch.advantages * ratio, batch.advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                )
                policy_loss = -surrogate.mean()
                value_loss = F.mse_loss(batch.returns, values.flatten())
                cost_value_loss = F.mse_loss(batch.cost_returns, cost_values.flatten())
                entropy_loss = -th.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * (value_loss + cost_value_loss)
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                for key, value in zip(losses, (policy_loss, value_loss, cost_value_loss, entropy_loss)):
                    losses[key].append(value.item())
            self._n_updates += 1
            if stop:
                break
        for key, values in losses.items():
            self.logger.record(f"train/{key}_loss", float(np.mean(values)))
        self.logger.record("train/approx_kl", float(np.mean(kl_divergences)))
        self.logger.record(
            "train/explained_variance",
            explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()),
        )
