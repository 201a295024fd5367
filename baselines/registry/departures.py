"""Each default of lkbench's that departs from the paper (or, for DDPG, from lkbench's first settings), held
as data: the setting, the value it departs from, and the reason. ``lkbench methods --verbose`` prints every
one beside the default it replaced, and the ``--set`` values that give the originals back
(:meth:`~baselines.registry.methods.Learner.original_settings`); ``docs/learning.md`` has the measurements.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Departure", "PPO_DEPARTURES", "DDPG_DEPARTURES"]


@dataclass(frozen=True)
class Departure:
    """A default of lkbench's that is not the paper's (where the paper is silent: not the library default
    its authors' code ran with, or for DDPG, of which the paper gives no settings, not lkbench's first
    setting), and why it was changed.

    :param setting: the settings field.
    :param original: the value it departs from (``--set setting=original`` gives it back).
    :param reason: what was measured that made lkbench depart from it (``docs/learning.md`` has the figures).
    """

    setting: str
    original: Any
    reason: str


PPO_DEPARTURES = (
    Departure(
        "learning_rate",
        3e-4,
        "at 3e-4 (with 640 gradient steps per rollout, mirror twins included) the updates' approximate KL "
        "reached 0.1-0.2 by 30k steps and diverged after 60k; the policy peaked at 37k steps and collapsed to "
        "full lock (docs/learning.md)",
    ),
    Departure(
        "batch_size",
        64,
        "128 rows = 64 transitions and their 64 mirror twins: plain PPO's number of gradient steps per "
        "rollout (320), instead of twice as many",
    ),
    Departure(
        "learning_rate_schedule",
        "constant",
        "a rate falling to 0 lets the last updates settle instead of moving a nearly deterministic policy",
    ),
    Departure(
        "log_std_init",
        0.0,
        "std 1 in the normalised action is +-0.8 rad of steering noise: a third of the first rollouts' "
        "steps sat at full lock (clipped); std 0.37 keeps that under 2 % (a 40 m curve needs ~0.12 rad)",
    ),
    Departure(
        "normalize_reward",
        False,
        "returns of up to ~45 made the value loss (2-10) dominate the shared encoder's clipped gradient; "
        "scaled returns keep it near 0.1",
    ),
)
"""Defaults of :class:`~baselines.registry.settings.PPOSettings` that depart from the paper's table, measured in
``docs/learning.md``."""


_DDPG_RECIPE = (
    "DrQ-v2's recipe for DDPG from pixels, taken together: with lkbench's first settings the actor steered at "
    "a bound on every step and learned nothing (1.24 m, 67 % departures at 8k steps); with these, 0.25 and "
    "0.28 m, 0 and 20 % departures at 100k on seeds 0 and 1 (docs/learning.md)"
)
DDPG_DEPARTURES = (
    Departure(
        "learning_rate", 1e-3, "stable-baselines3's 1e-3 pushed the actor to the steering bound; " + _DDPG_RECIPE
    ),
    Departure("batch_size", 64, _DDPG_RECIPE),
    Departure("tau", 0.005, _DDPG_RECIPE),
    Departure("learning_starts", 500, _DDPG_RECIPE),
    Departure("action_noise_std", 0.1, "wide early exploration, falling to 0.1; " + _DDPG_RECIPE),
    Departure("action_noise_final_std", None, _DDPG_RECIPE),
    Departure("n_steps", 1, _DDPG_RECIPE),
    Departure(
        "encoder",
        "separate",
        "one encoder trained by the critic's TD loss, the actor on its detached features; also 2 encoder "
        "passes per update instead of 5; " + _DDPG_RECIPE,
    ),
    Departure("normalize_reward", False, "as for the PPO family; " + _DDPG_RECIPE),
    Departure(
        "pre_tanh_penalty",
        0.0,
        "without it the actor sank into tanh's flat ends: on seeds 0 and 1 the car crawled at 2.5 km/h for "
        "20-30k of the first 40k steps and the 20k and 40k checkpoints stalled (a tenth of the route); with it "
        "every training episode from 10k steps on is driven to the end and those checkpoints complete it "
        "(docs/learning.md)",
    ),
)
"""Defaults of :class:`~baselines.registry.settings.DDPGSettings` that depart from lkbench's first DDPG (the paper
gives none)."""
