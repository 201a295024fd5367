"""An lkbench method plugin: PPO whose policy and value are linear in the LiDAR and PID observation.

``pip install -e examples/lkbench-linear`` adds the method ``linear-lidar-pid``: ``lkbench methods``
lists it and ``lkbench run --method linear-lidar-pid --set learning_rate=1e-3`` trains and evaluates
it, under the protocol of the built-in methods. The package declares the entry point
``linear-lidar-pid = lkbench_linear:METHOD`` in the group ``lkbench.methods`` (its pyproject.toml);
lkbench imports this module when it lists methods, and the torch code (:mod:`lkbench_linear.learner`)
only when the method trains.
"""

from typing import Literal

from pydantic import Field

from baselines.registry import Learner, LearnerSettings, Method

__all__ = ["METHOD", "LinearSettings"]


class LinearSettings(LearnerSettings):
    """``--set`` settings of ``linear-lidar-pid``: stable-baselines3 PPO's, with its defaults, and those of
    every learner (``gamma``, ``normalize_reward``, ``precision``)."""

    precision: Literal["fp32"] = "fp32"
    """A linear network has nothing to gain from bf16: it runs, and is recorded, in fp32."""
    learning_rate: float = Field(default=3e-4, gt=0)
    n_steps: int = Field(default=2048, ge=8)
    """Rollout length per environment (a budget sets it, as for the PPO family)."""
    batch_size: int = Field(default=64, ge=2)
    n_epochs: int = Field(default=10, ge=1)
    log_std_init: float = Field(default=-1.0, ge=-5, le=1)
    """Initial log standard deviation of the Gaussian policy (the PPO family's default)."""


METHOD = Method(
    "linear-lidar-pid",
    "PPO with a linear policy and value on LiDAR + PID (example plugin)",
    ("lidar", "pid"),
    Learner(
        "linear-ppo",
        LinearSettings,
        builder="lkbench_linear.learner:build",
        model_class="stable_baselines3:PPO",
        learns_in_rollouts=True,
    ),
)
