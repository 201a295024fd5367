"""Method name -> what it observes, how it is rewarded, how its model is built, trained and loaded.

Every method of the benchmark is one :class:`Method` row; the runner knows nothing else about them.
The built-in rows are :data:`METHODS`; a package adds its own by declaring an entry point in the
group ``lkbench.methods`` (:data:`ENTRY_POINT_GROUP`) that loads a :class:`Method` (or a callable
returning one): :func:`all_methods` holds both, :func:`plugins` says which plugins loaded and why
the others did not.
"""

from __future__ import annotations

import difflib
import functools
import importlib
import re
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from baselines.precision import Precision
from lkbench.errors import InputError
from lkbench.scenario import Reward

__all__ = [
    "Method",
    "Learner",
    "Departure",
    "METHODS",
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
    departures listed in :data:`PPO_DEPARTURES`."""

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
"""Defaults of :class:`PPOSettings` that depart from the paper's table, measured in ``docs/learning.md``."""

NOT_PPO_ARGUMENTS = frozenset(
    {"mirror", "precision", "normalize_reward", "learning_rate_schedule", "log_std_init", *CAPS_SETTINGS}
)
"""Fields of :class:`PPOSettings` that are not stable-baselines3 ``PPO`` arguments of the same name."""


class DDPGSettings(CAPSSettings):
    """stable-baselines3 DDPG with Gaussian exploration noise and DrQ-v2's recipe for pixels (the paper
    gives no DDPG settings; :data:`DDPG_DEPARTURES` lists what changed from lkbench's first ones)."""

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
"""Defaults of :class:`DDPGSettings` that depart from lkbench's first DDPG (the paper gives none)."""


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


def _resolve(path: str) -> Any:
    """``module:attribute`` imported now (the learners' torch code loads on first use, not on import)."""
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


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
        """A classical method's controller for ``scenario`` (:attr:`controller` imported now)."""
        if self.controller is None:
            raise ValueError(f"method {self.name} has no classical controller")
        return _resolve(self.controller)(scenario)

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


class UnknownMethod(InputError):
    """A method name that is neither built in (:data:`METHODS`) nor a loaded plugin's."""


ENTRY_POINT_GROUP = "lkbench.methods"
"""Entry-point group of method plugins: ``NAME = package.module:ATTRIBUTE``, a :class:`Method` called NAME
(or a callable returning one)."""
_PATH = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass(frozen=True)
class Plugin:
    """One entry point of :data:`ENTRY_POINT_GROUP`: the method it adds, or why it added none.

    :param name: the entry point's name (the method's).
    :param value: what it loads, ``package.module:attribute``.
    :param distribution: the package that declares it, with its version.
    :param method: the method; None when the plugin is broken.
    :param error: why it is broken (None when it loaded).
    """

    name: str
    value: str
    distribution: str
    method: Method | None = None
    error: str | None = None


def _plugin_method(loaded: Any, name: str) -> Method:
    """The :class:`Method` an entry point loaded, checked; ValueError / TypeError say what is wrong."""
    method = loaded() if callable(loaded) and not isinstance(loaded, Method) else loaded
    if not isinstance(method, Method):
        raise TypeError(f"loads a {type(method).__name__}, not a baselines.registry.Method")
    if method.name != name:
        raise ValueError(f"its method is called {method.name!r}: the entry point's name must be the method's")
    if method.learner is None:
        raise ValueError("its method has no learner (a plugin method trains; `lkbench eval --policy` drives others)")
    settings = method.learner.settings
    if not (isinstance(settings, type) and issubclass(settings, LearnerSettings)):
        raise TypeError(f"its settings {settings!r} do not subclass baselines.registry.LearnerSettings")
    unknown = [key for key in method.observation if key not in OBSERVATION_KEYS]
    if unknown or not method.observation:
        raise ValueError(f"observation {list(method.observation)} (allowed: some of {', '.join(OBSERVATION_KEYS)})")
    variants = get_args(Reward.model_fields["variant"].annotation)
    if method.reward_variant not in variants:
        raise ValueError(f"reward_variant {method.reward_variant!r} (allowed: {', '.join(variants)})")
    if method.learns_in_rollouts and "n_steps" not in settings.model_fields:
        raise ValueError("learns_in_rollouts needs an n_steps setting (the rollout length per environment)")
    bad = [path for path in (method.learner.builder, method.learner.model_class) if not _PATH.match(path)]
    if bad:
        raise ValueError(f"builder / model_class {bad} (allowed: 'package.module:attribute')")
    method.resolve_settings({})  # its defaults must validate
    return method


@functools.cache
def plugins() -> tuple[Plugin, ...]:
    """Every method plugin installed, loaded once per process; a broken one carries its error and
    does not stop the others (nor shadow a built-in method or an earlier plugin of the same name)."""
    found: list[Plugin] = []
    for entry in metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = entry.dist
        where = f"{dist.name} {dist.version}" if dist is not None else "unknown distribution"
        taken = next((p for p in found if p.name == entry.name and p.method is not None), None)
        try:
            if entry.name in METHODS:
                raise ValueError("a built-in method has this name")
            if taken is not None:
                raise ValueError(f"{taken.distribution} already adds a method of this name")
            method = _plugin_method(entry.load(), entry.name)
        except Exception as exc:  # noqa: BLE001 - any failure of a plugin's own code is that plugin's
            found.append(Plugin(entry.name, entry.value, where, error=f"{type(exc).__name__}: {exc}"))
            continue
        found.append(Plugin(entry.name, entry.value, where, method))
    return tuple(found)


def all_methods() -> dict[str, Method]:
    """The built-in methods, then those of the plugins that loaded."""
    return {**METHODS, **{p.name: p.method for p in plugins() if p.method is not None}}


def get_method(name: str, where: str = "--method") -> Method:
    """The method called ``name`` (built in or a plugin's); the error, led by ``where`` (the flag or file
    field that named it), lists the allowed names and the closest one, or says why a plugin did not load."""
    methods = all_methods()
    if isinstance(name, str) and name in methods:
        return methods[name]
    broken = next((p for p in plugins() if p.name == name and p.method is None), None)
    if broken is not None:
        raise UnknownMethod(
            f"{where}: {name!r} is a plugin that did not load ({broken.value} from {broken.distribution}: "
            f"{broken.error})"
        )
    hint = difflib.get_close_matches(name, methods, n=1) if isinstance(name, str) else []
    did_you_mean = f"; did you mean '{hint[0]}'?" if hint else ""
    raise UnknownMethod(f"{where}: {name!r} is not a method (allowed: {', '.join(methods)}){did_you_mean}")


def outside_method(name: str, observation: tuple[str, ...], spec: str) -> Method:
    """The row an outside policy (``lkbench eval --policy``) is evaluated under: its observation keys, no
    learner (lkbench does not train it) and the scenario's own reward."""
    return Method(name, f"an outside policy: {spec}", observation, None)
