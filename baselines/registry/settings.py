"""The learners' settings schemas (pydantic): what every learner holds, CAPS's smoothness terms, the PPO
family's, DDPG's and VL-SAFE's; each field's docstring is its description. Where a default departs from the
paper, :mod:`baselines.registry.departures` says why.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from baselines.precision import Precision

__all__ = [
    "LearnerSettings",
    "CAPSSettings",
    "CAPS_SETTINGS",
    "PPOSettings",
    "NOT_PPO_ARGUMENTS",
    "DDPGSettings",
    "VLSafeSettings",
]


class _Settings(BaseModel):
    # Each field's docstring is its description (``lkbench methods --verbose`` prints some).
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class LearnerSettings(_Settings):
    """What every learner's settings hold."""

    precision: Precision = "auto"
    """Numeric path of the networks (``baselines/precision.py``): ``auto`` is bf16 mixed precision where
    the device has native bf16, else fp32; a run records the resolved value in ``config.yaml``."""
    gamma: float = Field(default=0.99, gt=0, le=1)
    """Discount of the returns (and of ``normalize_reward``'s running return)."""
    normalize_reward: bool = False
    """Divide training rewards by a running standard deviation of the discounted return (stable-baselines3's
    ``VecNormalize(norm_obs=False)``): keeps value targets near unit scale whatever the scenario's reward
    weights. Training only: the policy never sees rewards, so evaluation is unaffected."""


class CAPSSettings(LearnerSettings):
    """The smoothness terms of CAPS (Mysore et al., ICRA 2021) that every built-in learner adds to its policy
    loss (``baselines/caps.py``, ``docs/learning.md``); both are off by default."""

    caps_temporal: float = Field(default=0.0, ge=0)
    """CAPS lambda_T: weight of the mean Euclidean distance between the actions of consecutive states (0: off)."""
    caps_spatial: float = Field(default=0.0, ge=0)
    """CAPS lambda_S: weight of the mean Euclidean distance between the actions of s and of s~ near it (0: off)."""
    caps_spatial_sigma: float = Field(default=0.05, gt=0)
    """CAPS sigma: std of the Gaussian s~ - s on the image (as floats in [0, 1]), LiDAR (per range) and PID inputs."""


CAPS_SETTINGS = tuple(name for name in CAPSSettings.model_fields if name not in LearnerSettings.model_fields)
"""The fields of :class:`CAPSSettings`: the same names and defaults for the PPO family, VL-SAFE and DDPG."""


class PPOSettings(CAPSSettings):
    """The PPO family's settings (overridable with ``--set name=value``): the paper's table except the
    departures listed in :data:`~baselines.registry.departures.PPO_DEPARTURES`."""

    normalize_reward: bool = True
    learning_rate: float = Field(default=1e-4, gt=0)
    n_steps: int = Field(default=2048, ge=8)
    batch_size: int = Field(default=128, ge=2)
    n_epochs: int = Field(default=10, ge=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    clip_range: float = Field(default=0.2, gt=0)
    ent_coef: float = Field(default=0.0, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float = Field(default=0.5, gt=0)
    target_kl: float | None = Field(default=None, gt=0)
    """Stop an update's epochs once the approximate KL divergence from the rollout's policy passes
    1.5 x this (stable-baselines3's rule); None: no limit (the paper's)."""
    learning_rate_schedule: Literal["constant", "linear"] = "linear"
    """``linear``: the learning rate falls linearly from ``learning_rate`` to 0 over the run."""
    log_std_init: float = Field(default=-1.0, ge=-5, le=1)
    """Initial log standard deviation of the Gaussian policy (0: std 1 in the normalised action, i.e.
    0.8 rad of steering with the default ``ego.max_steering_rad``)."""
    mirror: bool = True
    """Mirror augmentation (the ``blip-fuseppo`` family; off for plain ``ppo``-style ablations only if set)."""


NOT_PPO_ARGUMENTS = frozenset(
    {"mirror", "precision", "normalize_reward", "learning_rate_schedule", "log_std_init", *CAPS_SETTINGS}
)
"""Fields of :class:`PPOSettings` that are not stable-baselines3 ``PPO`` arguments of the same name."""


class DDPGSettings(CAPSSettings):
    """stable-baselines3 DDPG with Gaussian exploration noise and DrQ-v2's recipe for pixels (the paper
    gives no DDPG settings; :data:`~baselines.registry.departures.DDPG_DEPARTURES` lists what changed from lkbench's
    first ones)."""

    normalize_reward: bool = True
    learning_rate: float = Field(default=1e-4, gt=0)
    buffer_size: int | None = Field(default=None, ge=100)
    """None: as many transitions as fit in ``buffer_memory_gb`` (observations are stored twice)."""
    buffer_memory_gb: float = Field(default=4.0, gt=0)
    learning_starts: int = Field(default=2000, ge=0)
    """Steps of uniformly random actions before the first update."""
    batch_size: int = Field(default=128, ge=2)
    tau: float = Field(default=0.01, gt=0, le=1)
    train_freq: int = Field(default=4, ge=1)
    """Environment steps per gradient step: 4 keeps DDPG's CNN updates inside the CPU budgets."""
    gradient_steps: int = Field(default=1, ge=1)
    action_noise_std: float = Field(default=0.5, ge=0)
    """Standard deviation of the Gaussian exploration noise (normalised action) at the start of the run."""
    action_noise_final_std: float | None = Field(default=0.1, ge=0)
    """Standard deviation at the end of the run, reached linearly; None: ``action_noise_std`` throughout."""
    n_steps: int = Field(default=3, ge=1, le=20)
    """Rewards in the critic's n-step return target (1: one-step TD)."""
    encoder: Literal["separate", "critic"] = "critic"
    """``separate``: actor and critic train their own image encoder; ``critic``: one encoder, trained by the
    critic's loss only (DrQ-v2's choice; see ``baselines/ddpg.py``)."""
    pre_tanh_penalty: float = Field(default=0.01, ge=0)
    """Weight of the mean squared pre-tanh output in the actor's loss (``encoder: critic`` only): keeps the
    actor out of tanh's flat ends, where the critic's gradient no longer reaches it."""

    @model_validator(mode="after")
    def _actor_terms_need_the_shared_encoder(self) -> DDPGSettings:
        if self.encoder == "critic":
            return self
        if self.pre_tanh_penalty:
            raise ValueError(
                f"pre_tanh_penalty ({self.pre_tanh_penalty}) acts in the actor update of encoder: critic only; "
                "with encoder: separate set pre_tanh_penalty=0"
            )
        if self.caps_temporal or self.caps_spatial:
            raise ValueError(
                "caps_temporal and caps_spatial act in the actor update of encoder: critic only; "
                "with encoder: separate set them to 0"
            )
        return self


class VLSafeSettings(PPOSettings):
    """PPO with reward and cost critics gated by the VLM safety score (see ``baselines/vl_safe.py``)."""

    mirror: bool = False
    batch_size: int = Field(default=64, ge=2)
    """The paper's 64: without mirror twins that makes the PPO family's 320 gradient steps per rollout."""
    cost_gamma: float = Field(default=0.99, gt=0, le=1)
    lagrangian: bool = False
    """Adapt a multiplier that keeps the mean episode cost under ``cost_limit``."""
    cost_limit: float = Field(default=1.0, ge=0)
    lagrange_lr: float = Field(default=0.05, gt=0)
