"""Method name -> what it observes, how it is rewarded, how its model is built, trained and loaded.

Every method of the benchmark is one :class:`Method` row; the runner knows nothing else about them.
The built-in rows are :data:`METHODS`; a package adds its own by declaring an entry point in the
group ``lkbench.methods`` (:data:`ENTRY_POINT_GROUP`) that loads a :class:`Method` (or a callable
returning one): :func:`all_methods` holds both, :func:`plugins` says which plugins loaded and why
the others did not.

The package: :mod:`~baselines.registry.settings` (the learners' settings schemas),
:mod:`~baselines.registry.departures` (each default's departure from the paper, with its reason, as
data), :mod:`~baselines.registry.methods` (the method table) and :mod:`~baselines.registry.plugins`
(entry-point loading); every name is importable from ``baselines.registry`` itself.
"""

from __future__ import annotations

from baselines.registry.departures import DDPG_DEPARTURES, PPO_DEPARTURES, Departure
from baselines.registry.methods import (
    DDPG,
    METHODS,
    MIRROR_PPO,
    OBSERVATION_KEYS,
    REFERENCE_KINDS,
    VL_SAFE,
    Learner,
    LevelController,
    Method,
    method_label,
    outside_method,
)
from baselines.registry.plugins import ENTRY_POINT_GROUP, Plugin, UnknownMethod, all_methods, get_method, plugins
from baselines.registry.settings import (
    CAPS_SETTINGS,
    NOT_PPO_ARGUMENTS,
    CAPSSettings,
    DDPGSettings,
    LearnerSettings,
    PPOSettings,
    VLSafeSettings,
)

__all__ = [
    "Method",
    "Learner",
    "LevelController",
    "Departure",
    "METHODS",
    "MIRROR_PPO",
    "VL_SAFE",
    "DDPG",
    "LearnerSettings",
    "CAPSSettings",
    "CAPS_SETTINGS",
    "PPOSettings",
    "NOT_PPO_ARGUMENTS",
    "PPO_DEPARTURES",
    "DDPG_DEPARTURES",
    "DDPGSettings",
    "VLSafeSettings",
    "get_method",
    "UnknownMethod",
    "OBSERVATION_KEYS",
    "ENTRY_POINT_GROUP",
    "Plugin",
    "plugins",
    "all_methods",
    "outside_method",
    "REFERENCE_KINDS",
    "method_label",
]
