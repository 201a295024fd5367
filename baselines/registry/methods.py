"""The method table: each method of the benchmark one :class:`Method` row (what it observes, how it is
rewarded, its :class:`Learner`: settings, builder, model class, and the departures of its defaults), the
built-in rows :data:`METHODS`, and the row an outside policy is evaluated under.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from baselines.registry.departures import DDPG_DEPARTURES, PPO_DEPARTURES, Departure
from baselines.registry.settings import DDPGSettings, PPOSettings, VLSafeSettings, _Settings

__all__ = [
    "Learner",
    "LevelController",
    "MIRROR_PPO",
    "VL_SAFE",
    "DDPG",
    "OBSERVATION_KEYS",
    "Method",
    "METHODS",
    "REFERENCE_KINDS",
    "method_label",
    "outside_method",
]


def _resolve(path: str) -> Any:
    """``module:attribute`` imported now (the learners' torch code loads on first use, not on import)."""
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


class LevelController:
    """A classical controller on a scenario family, built for each episode from the level it drives.

    A controller takes its settings from the scenario it is built for (``pid-sensors``: the lane width its
    detector assumes, the speed the car starts at); a family's own fields are no level's, so each level
    gets a controller of its own, as the environment's sensors do. Call it as ``act(obs, env)``.

    :param factory: builds the controller of one concrete scenario.
    """

    def __init__(self, factory: Any):
        self.factory = factory
        self.level_controller: Any = None
        self.level_scenario: Any = None  # what level_controller was built for; None: build on the next step

    def reset(self) -> None:
        """Forget the episode: the next step builds the controller of the level the reset drew."""
        self.level_scenario = None

    def __call__(self, obs: Any, env: Any) -> Any:
        if env.scenario is not self.level_scenario:
            self.level_controller, self.level_scenario = self.factory(env.scenario), env.scenario
        return self.level_controller(obs, env)


@dataclass(frozen=True)
class Learner:
    """How a family of methods learns: its settings, how a fresh model is built, what loads a saved one.

    :param builder: ``module:function(env, settings, seed, device, tensorboard_log, steps)`` returning
        a fresh stable-baselines3 model on the vectorised ``env``.
    :param model_class: ``module:Class`` whose ``load`` reads the saved model.
    :param learns_in_rollouts: on-policy: trains in whole rollouts of ``settings.n_steps`` per env.
    :param scores_safety: the environment adds the VLM safety scorer (``info['safety_p']``).
    :param departures: defaults of its settings that depart from :attr:`departs_from`, with the reason.
    :param departs_from: what those defaults depart from (the paper's table, where it has one).
    """

    name: str
    settings: type[_Settings]
    builder: str
    model_class: str
    learns_in_rollouts: bool
    scores_safety: bool = False
    departures: tuple[Departure, ...] = ()
    departs_from: str = "the paper's table"

    def original_settings(self) -> dict[str, Any]:
        """``--set`` values that give back the settings it departs from (:attr:`departs_from`)."""
        return {d.setting: d.original for d in self.departures}

    def build(self, env, settings: BaseModel, seed: int, device: str, tensorboard_log: str | None, steps: int):
        return _resolve(self.builder)(env, settings, seed, device, tensorboard_log, steps)

    def load(self, path, device: str = "cpu", **kwargs):
        return _resolve(self.model_class).load(path, device=device, **kwargs)


MIRROR_PPO = Learner(
    "ppo",
    PPOSettings,
    "baselines.agents:build_mirror_ppo",
    "baselines.fuse_ppo:MirrorPPO",
    True,
    departures=PPO_DEPARTURES,
)
VL_SAFE = Learner(
    "vl-safe",
    VLSafeSettings,
    "baselines.agents:build_vl_safe",
    "baselines.vl_safe:VLSafePPO",
    True,
    scores_safety=True,
    departures=tuple(d for d in PPO_DEPARTURES if d.setting != "batch_size"),
)
DDPG = Learner(
    "ddpg",
    DDPGSettings,
    "baselines.agents:build_ddpg",
    "baselines.ddpg:PixelDDPG",
    False,
    departures=DDPG_DEPARTURES,
    departs_from="lkbench's first DDPG (the paper gives no DDPG settings)",
)


OBSERVATION_KEYS = ("image", "lidar", "pid", "semantic")
"""The observation keys a method can see: the sensors :func:`baselines.agents.sensors_for` makes."""


@dataclass(frozen=True)
class Method:
    """One method of the benchmark.

    :param observation: observation keys its policy sees (a subset of :data:`OBSERVATION_KEYS`).
    :param learner: how it learns; None for the classical controllers, which do not.
    :param reward_variant: ``hybrid`` (the paper's) or ``linear`` (the reward ablation).
    :param defaults: overrides of some of its learner's settings.
    :param controller: a classical method's ``module:factory``, called with the evaluated scenario, returning
        a controller ``act(obs, env) -> action`` (with ``reset()`` where it keeps state between steps).
    :param reference: what kind of reference row a classical method is (:data:`REFERENCE_KINDS`): ``oracle``
        (the simulator's ground truth) or ``sensors`` (the learners' observation only); ``compare`` labels it so.
    """

    name: str
    summary: str
    observation: tuple[str, ...]
    learner: Learner | None
    reward_variant: str = "hybrid"
    defaults: tuple[tuple[str, Any], ...] = ()
    controller: str | None = None
    reference: str | None = None

    @property
    def family(self) -> str:
        """The learner's name, or ``classical`` (recorded in ``config.yaml``)."""
        return self.learner.name if self.learner else "classical"

    @property
    def trains(self) -> bool:
        """Whether ``lkbench run`` trains this method (the classical controller does not)."""
        return self.learner is not None

    @property
    def settings(self) -> type[_Settings] | None:
        return self.learner.settings if self.learner else None

    @property
    def learns_in_rollouts(self) -> bool:
        return self.learner is not None and self.learner.learns_in_rollouts

    @property
    def scores_safety(self) -> bool:
        return self.learner is not None and self.learner.scores_safety

    @property
    def uses_semantic(self) -> bool:
        return "semantic" in self.observation

    def resolve_settings(self, overrides: dict[str, Any]) -> _Settings:
        """The method's settings with ``overrides`` applied (validated; raises pydantic's error)."""
        if self.learner is None:
            if overrides:
                raise ValueError(f"method {self.name} has no settings (got {sorted(overrides)})")
            return _Settings()
        return self.learner.settings.model_validate({**dict(self.defaults), **overrides})

    def _learner(self) -> Learner:
        if self.learner is None:
            raise ValueError(f"method {self.name} does not train")
        return self.learner

    def build_model(self, env, settings: BaseModel, seed: int, device: str, tensorboard_log: str | None, steps: int):
        """A fresh model on the vectorised ``env`` (threads: one per process, set by the caller)."""
        return self._learner().build(env, settings, seed, device, tensorboard_log, steps)

    def load_model(self, path, device: str = "cpu", **kwargs):
        """A saved model; ``kwargs`` go to stable-baselines3's ``load`` (``env=`` to train on)."""
        return self._learner().load(path, device=device, **kwargs)

    def build_controller(self, scenario) -> Any:
        """A classical method's controller for ``scenario`` (:attr:`controller` imported now); on a scenario
        family, one that is built again for each episode's level (:class:`LevelController`)."""
        if self.controller is None:
            raise ValueError(f"method {self.name} has no classical controller")
        factory = _resolve(self.controller)
        return LevelController(factory) if scenario.family is not None else factory(scenario)

    @property
    def label(self) -> str:
        """The name as comparisons print it: a reference row says which kind it is."""
        return f"{self.name} (reference: {self.reference})" if self.reference else self.name


FULL = ("image", "lidar", "pid", "semantic")
METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method(
            "blip-fuseppo",
            "PPO on image + LiDAR + PID + BLIP caption tokens, hybrid reward, mirror augmentation",
            FULL,
            MIRROR_PPO,
        ),
        Method(
            "ppo-pid",
            "the same without the semantic branch (the paper's 'no VLM' ablation)",
            ("image", "lidar", "pid"),
            MIRROR_PPO,
        ),
        Method(
            "ppo",
            "the same without semantic and PID branches (the paper's image + LiDAR agent)",
            ("image", "lidar"),
            MIRROR_PPO,
        ),
        Method(
            "blip-fuseppo-linear",
            "blip-fuseppo with the linear reward (the paper's reward ablation)",
            FULL,
            MIRROR_PPO,
            reward_variant="linear",
        ),
        Method(
            "ddpg",
            "stable-baselines3 DDPG on image + LiDAR, same reward: the vision-based baseline",
            ("image", "lidar"),
            DDPG,
        ),
        Method(
            "vl-safe",
            "VL-SAFE-style PPO: reward and cost critics, advantage gated by a VLM safety score",
            ("image", "lidar"),
            VL_SAFE,
        ),
        Method(
            "pid",
            "the classical lane-keeping assistant on ground truth (the oracle reference); no training, same evaluation",
            (),
            None,
            controller="baselines.classical:oracle_controller",
            reference="oracle",
        ),
        Method(
            "pid-sensors",
            "the classical pipeline on the learners' observation only (the sensors reference): Hough lane "
            "tracking, the same steering law, IDM on the LiDAR; no training, same evaluation",
            ("image", "lidar", "pid"),
            None,
            controller="baselines.classical_sensors:sensor_lane_keeper",
            reference="sensors",
        ),
    ]
}


REFERENCE_KINDS = {
    "oracle": "steers and follows on the simulator's ground truth (lane geometry, the leader's position and speed)",
    "sensors": "sees only what the learners see (camera image, LiDAR scan, PID feature) and its own commands",
}
"""The kinds of reference row a classical method can be, and what each means."""


def method_label(name: str) -> str:
    """How comparisons print the method called ``name``: a built-in reference row says which kind it is."""
    method = METHODS.get(name)
    return method.label if method is not None else name


def outside_method(name: str, observation: tuple[str, ...], spec: str) -> Method:
    """The row an outside policy (``lkbench eval --policy``) is evaluated under: its observation keys, no
    learner (lkbench does not train it) and the scenario's own reward."""
    return Method(name, f"an outside policy: {spec}", observation, None)
