"""Method name -> what it observes, how it is rewarded, how its model is built, trained and loaded.

Every method of the benchmark is one :class:`Method` row; the runner knows nothing else about them.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Method", "METHODS", "PPOSettings", "DDPGSettings", "VLSafeSettings", "get_method", "UnknownMethod"]


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PPOSettings(_Settings):
    """The paper's PPO table (overridable with ``--set name=value``)."""

    learning_rate: float = Field(default=3e-4, gt=0)
    n_steps: int = Field(default=2048, ge=8)
    batch_size: int = Field(default=64, ge=2)
    n_epochs: int = Field(default=10, ge=1)
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    clip_range: float = Field(default=0.2, gt=0)
    ent_coef: float = Field(default=0.0, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float = Field(default=0.5, gt=0)
    mirror: bool = True
    """Mirror augmentation (the ``blip-fuseppo`` family; off for plain ``ppo``-style ablations only if set)."""


class DDPGSettings(_Settings):
    """stable-baselines3 DDPG with Gaussian exploration noise."""

    learning_rate: float = Field(default=1e-3, gt=0)
    buffer_size: int | None = Field(default=None, ge=100)
    """None: as many transitions as fit in ``buffer_memory_gb`` (observations are stored twice)."""
    buffer_memory_gb: float = Field(default=4.0, gt=0)
    learning_starts: int = Field(default=500, ge=0)
    batch_size: int = Field(default=64, ge=2)
    tau: float = Field(default=0.005, gt=0, le=1)
    gamma: float = Field(default=0.99, gt=0, le=1)
    train_freq: int = Field(default=4, ge=1)
    """Environment steps per gradient step: 4 keeps DDPG's CNN updates inside the CPU budgets."""
    gradient_steps: int = Field(default=1, ge=1)
    action_noise_std: float = Field(default=0.1, ge=0)


class VLSafeSettings(PPOSettings):
    """PPO with reward and cost critics gated by the VLM safety score (see ``baselines/vl_safe.py``)."""

    mirror: bool = False
    cost_gamma: float = Field(default=0.99, gt=0, le=1)
    lagrangian: bool = False
    """Adapt a multiplier that keeps the mean episode cost under ``cost_limit``."""
    cost_limit: float = Field(default=1.0, ge=0)
    lagrange_lr: float = Field(default=0.05, gt=0)


Family = Literal["ppo", "ddpg", "vl-safe", "classical"]


@dataclass(frozen=True)
class Method:
    """One method of the benchmark.

    :param observation: observation keys its policy sees (a subset of image, lidar, pid, semantic).
    :param reward_variant: ``hybrid`` (the paper's) or ``linear`` (the reward ablation).
    :param settings: the pydantic settings class; ``defaults`` overrides some of its fields.
    """

    name: str
    summary: str
    family: Family
    observation: tuple[str, ...]
    reward_variant: str = "hybrid"
    settings: type[_Settings] | None = None
    defaults: tuple[tuple[str, Any], ...] = ()

    @property
    def trains(self) -> bool:
        """Whether ``lkbench run`` trains this method (the classical controller does not)."""
        return self.family != "classical"

    @property
    def uses_semantic(self) -> bool:
        return "semantic" in self.observation

    def resolve_settings(self, overrides: dict[str, Any]) -> _Settings:
        """The method's settings with ``overrides`` applied (validated; raises pydantic's error)."""
        if self.settings is None:
            if overrides:
                raise ValueError(f"method {self.name} has no settings (got {sorted(overrides)})")
            return _Settings()
        return self.settings.model_validate({**dict(self.defaults), **overrides})


FULL = ("image", "lidar", "pid", "semantic")
METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method(
            "blip-fuseppo",
            "PPO on image + LiDAR + PID + BLIP caption tokens, hybrid reward, mirror augmentation",
            "ppo",
            FULL,
            settings=PPOSettings,
        ),
        Method(
            "ppo-pid",
            "the same without the semantic branch (the paper's 'no VLM' ablation)",
            "ppo",
            ("image", "lidar", "pid"),
            settings=PPOSettings,
        ),
        Method(
            "ppo",
            "the same without semantic and PID branches (the paper's image + LiDAR agent)",
            "ppo",
            ("image", "lidar"),
            settings=PPOSettings,
        ),
        Method(
            "blip-fuseppo-linear",
            "blip-fuseppo with the linear reward (the paper's reward ablation)",
            "ppo",
            FULL,
            reward_variant="linear",
            settings=PPOSettings,
        ),
        Method(
            "ddpg",
            "stable-baselines3 DDPG on image + LiDAR, same reward: the vision-based baseline",
            "ddpg",
            ("image", "lidar"),
            settings=DDPGSettings,
        ),
        Method(
            "vl-safe",
            "VL-SAFE-style PPO: reward and cost critics, advantage gated by a VLM safety score",
            "vl-safe",
            ("image", "lidar"),
            settings=VLSafeSettings,
        ),
        Method(
            "pid", "the classical lane-keeping assistant on ground truth; no training, same evaluation", "classical", ()
        ),
    ]
}


class UnknownMethod(ValueError):
    """A method name that is not in :data:`METHODS`."""


def get_method(name: str, where: str = "--method") -> Method:
    """The method called ``name``; the error, led by ``where`` (the flag or file field that named it),
    lists the allowed names and the closest one."""
    if isinstance(name, str) and name in METHODS:
        return METHODS[name]
    hint = difflib.get_close_matches(name, METHODS, n=1) if isinstance(name, str) else []
    did_you_mean = f"; did you mean '{hint[0]}'?" if hint else ""
    raise UnknownMethod(f"{where}: {name!r} is not a method (allowed: {', '.join(METHODS)}){did_you_mean}")
