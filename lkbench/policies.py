"""Outside policies: a policy trained or written elsewhere, driven by lkbench's evaluation protocol.

A SPEC (``lkbench eval --policy SPEC``) is one of

- a stable-baselines3 model file (``model.zip``) of any algorithm stable-baselines3 can load: ``--algo``
  names it (an SB3 algorithm or ``package.module:Class``), or the file says through its saved policy
  class (``stable_baselines3.sac.policies``: SAC, ``td3.policies``: TD3, also for DDPG's files,
  ``dqn.policies``: DQN; the actor-critic policy with PPO's ``clip_range`` saved beside it: PPO).
  Its ``VecNormalize`` statistics (``--vecnormalize FILE``) normalise the observations as in training;
- ``package.module:factory``, a callable (called with no argument) whose result has
  ``predict(obs, deterministic=True)`` as stable-baselines3's models do, or is a function
  ``obs -> action``, or a controller ``(obs, env) -> action`` that also reads the simulator (as
  lkbench's classical controller does: ``baselines.classical:LaneKeepingAssistant`` is one);
- ``agent:NAME``, a shipped agent (``lkbench agents``), or ``agent:PATH.json``, an exported agent's card
  (:mod:`lkbench.shipped_agents`): its policy, with the sensing, reward and termination it trained with.

A ``predict`` policy is driven as the built-in learners are: :data:`~lkbench.protocol.EVAL_BATCH`
trials in lockstep, each call a batch (a dict of arrays, one row per trial) answered with one action
per row (or ``(actions, state)``, as stable-baselines3 answers). Functions and controllers are driven as
``pid`` is: one trial at a time, one observation per call. The observation is the scenario's sensors
(its camera size, LiDAR beams, ...) for the keys the policy observes: those of its observation space,
else ``--observation`` (default :data:`DEFAULT_OBSERVATION`). A policy that declares an observation or
action space (every SB3 model does) is refused before any trial where it is not the scenario's.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import pickle
import re
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from baselines.registry import OBSERVATION_KEYS, Method, outside_method
from lkbench.run_folder import RunFolder, RunInputError
from lkbench.shipped_agents import AGENT_PREFIX, AgentCard, agent_card, is_agent_spec, load_agent

__all__ = [
    "OutsidePolicy",
    "load_outside_policy",
    "reload_policy",
    "parse_observation",
    "observation_keys",
    "read_model",
    "is_factory",
    "default_name",
    "file_sha256",
    "SB3_ALGORITHMS",
    "DEFAULT_OBSERVATION",
    "ALLOWED_SPECS",
]

SB3_ALGORITHMS = {name.lower(): f"stable_baselines3:{name}" for name in ("A2C", "DDPG", "DQN", "PPO", "SAC", "TD3")}
"""``--algo`` names and the classes they load with; ``package.module:Class`` names any other."""
DEFAULT_OBSERVATION = ("image", "lidar", "pid")
"""What a ``module:factory`` policy observes without ``--observation``: what ``gym.make("lkbench/LaneKeeping-v0")``
observes (its default sensors)."""
SEMANTIC_MIRROR_KEY = "semantic_mirror"
"""Made by the ``semantic`` sensors beside ``semantic`` when the scenario mirrors captions."""
ALLOWED_SPECS = "a stable-baselines3 model .zip, or package.module:factory importable here"
_DOTTED = r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*"
_FACTORY = re.compile(rf"^{_DOTTED}:[A-Za-z_]\w*$")
_LOAD_ERRORS = (
    zipfile.BadZipFile,
    EOFError,
    KeyError,
    ValueError,
    TypeError,
    RuntimeError,
    OSError,
    AttributeError,
    ImportError,
    pickle.UnpicklingError,
    # stable-baselines3 asserts on a file of another algorithm (`--algo sac` for PPO's file).
    AssertionError,
    KeyError,
)
"""What reading a damaged or foreign model file raises (ImportError, AttributeError: a class it names is gone)."""
Drive = Literal["predict", "function", "controller"]


def _short(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, in hex."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_model(path: Path, load: Callable[[Path], Any], what: str, allowed: str) -> Any:
    """``load(path)``; a missing, truncated or foreign file is a :class:`RunInputError` naming it, ``what``
    it should have been and what is ``allowed``."""
    path = Path(path)
    if not path.is_file():
        raise RunInputError(f"{path}: missing (allowed: {allowed})")
    try:
        return load(path)
    except _LOAD_ERRORS as exc:
        raise RunInputError(f"{path}: not a readable {what} ({_short(exc)}) (allowed: {allowed})") from None


def parse_observation(text: str) -> tuple[str, ...]:
    """``--observation``: comma-separated keys of :data:`~baselines.registry.OBSERVATION_KEYS`, or ``none``
    (a controller that reads only the simulator)."""
    if text.strip() == "none":
        return ()
    keys = tuple(dict.fromkeys(key.strip() for key in text.split(",") if key.strip()))
    unknown = [key for key in keys if key not in OBSERVATION_KEYS]
    if unknown or not keys:
        raise RunInputError(
            f"--observation: {text!r} (allowed: comma-separated keys of {', '.join(OBSERVATION_KEYS)}, or none)"
        )
    return tuple(key for key in OBSERVATION_KEYS if key in keys)


def observation_keys(space: Any) -> tuple[str, ...] | None:
    """The sensor keys that make an observation ``space``, in lkbench's order; None when no sensors do
    (not a ``Dict``, or a key no sensor makes)."""
    if not isinstance(space, spaces.Dict):
        return None
    keys = [key for key in space.spaces if key != SEMANTIC_MIRROR_KEY]
    if any(key not in OBSERVATION_KEYS for key in keys):
        return None
    return tuple(key for key in OBSERVATION_KEYS if key in keys)


@dataclass(frozen=True)
class ActionBounds:
    """The actions an outside policy may return: the action space's shape and its bounds."""

    shape: tuple[int, ...]
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def of(cls, space: spaces.Space) -> ActionBounds:
        shape = tuple(space.shape or ())
        low = np.broadcast_to(getattr(space, "low", -np.inf), shape)
        return cls(shape, low, np.broadcast_to(getattr(space, "high", np.inf), shape))


def _checked_action(action: Any, bounds: ActionBounds, rows: int | None, spec: str, what: str) -> np.ndarray:
    """``action`` as an array of the space's shape (``rows`` of them for a batch), of finite numbers in its
    bounds, else a :class:`RunInputError` naming the policy and what is wrong with its answer."""
    shape = bounds.shape if rows is None else (rows, *bounds.shape)
    allowed = f"(allowed: finite numbers of shape {shape}, each in the action space's [{bounds.low.min():g}, " + (
        f"{bounds.high.max():g}])"
    )
    try:
        array = np.asarray(action)
    except (ValueError, TypeError) as exc:  # ragged lists
        raise RunInputError(f"--policy {spec}: returned {_short(exc)} for {what} {allowed}") from None
    if not np.issubdtype(array.dtype, np.number) or array.shape != shape:
        raise RunInputError(f"--policy {spec}: returned {array.dtype} of shape {array.shape} for {what} {allowed}")
    if not np.all(np.isfinite(array)):
        kinds = " and ".join(
            name
            for name, found in (("NaN", np.isnan(array).any()), ("infinite values", np.isinf(array).any()))
            if found
        )
        raise RunInputError(f"--policy {spec}: returned {kinds} for {what} {allowed}")
    outside = (array < bounds.low) | (array > bounds.high)
    if outside.any():
        raise RunInputError(
            f"--policy {spec}: returned {array[outside].flat[0]:g}, outside the action space, for {what} {allowed}; "
            "the environment would clip it unseen, so a policy that means to saturate clips its own actions"
        )
    return array


def _answer(call: Callable[[], Any], spec: str, what: str) -> Any:
    """What the policy's own code returns; an exception it raises is a :class:`RunInputError` naming it."""
    try:
        return call()
    except Exception as exc:  # noqa: BLE001 - whatever the policy's code raises, it failed on this input
        raise RunInputError(f"--policy {spec}: raised {_short(exc)} on {what}") from None


class _BatchDriver:
    """A ``predict`` policy as :class:`~baselines.agents.BatchedPolicy` calls it, its actions checked
    and, with VecNormalize statistics, its observations normalised as in its training."""

    def __init__(self, policy: Any, bounds: ActionBounds, spec: str, normalizer: Any = None):
        self.policy, self.bounds, self.spec, self.normalizer = policy, bounds, spec, normalizer

    def predict(self, batch: dict[str, np.ndarray], deterministic: bool = True) -> tuple[np.ndarray, None]:
        if self.normalizer is not None:
            batch = self.normalizer.normalize_obs(batch)
        rows = len(next(iter(batch.values())))
        what = f"a batch of {rows} observations"
        answer = _answer(lambda: self.policy.predict(batch, deterministic=deterministic), self.spec, what)
        actions = answer[0] if isinstance(answer, tuple) else answer
        return _checked_action(actions, self.bounds, rows, self.spec, what), None


class _SerialDriver:
    """A function ``obs -> action`` or a controller ``(obs, env) -> action`` as
    :func:`~lkbench.evaluation.run_episodes` calls it, its actions checked."""

    def __init__(self, act: Callable, reads_env: bool, bounds: ActionBounds, spec: str):
        self.act, self.reads_env, self.bounds, self.spec = act, reads_env, bounds, spec

    def __call__(self, obs: Any, env: Any) -> np.ndarray:
        action = _answer(lambda: self.act(obs, env) if self.reads_env else self.act(obs), self.spec, "an observation")
        return _checked_action(action, self.bounds, None, self.spec, "an observation")


@dataclass(frozen=True)
class OutsidePolicy:
    """A loaded outside policy and what ``config.yaml`` records of it.

    :param spec: the SPEC it was loaded from.
    :param policy: the loaded object (a model, the factory's result).
    :param drive: ``predict`` (batches, in lockstep), ``function`` or ``controller`` (one trial at a time).
    :param observation: the sensor keys its environment is built with.
    :param observation_space: the observation space it declares (None: it declares none).
    :param action_space: the action space it declares (None: it declares none).
    :param record: the ``policy`` section of ``config.yaml``: spec, kind, file and its SHA-256, algorithm,
        VecNormalize statistics, how it is driven.
    :param normalizer: its VecNormalize statistics, or None.
    :param agent: the card of an agent (``agent:NAME``): its name, seed and budget are the defaults it is
        evaluated under, and its evaluations keep the scenario sections it trained with; None for others.
    """

    spec: str
    policy: Any
    drive: Drive
    observation: tuple[str, ...]
    observation_space: spaces.Space | None
    action_space: spaces.Space | None
    record: dict[str, Any]
    normalizer: Any = None
    agent: AgentCard | None = None
    steps_trained: int = 0
    """The training steps it says it had (a model file's ``num_timesteps``, an agent's card); 0: none known."""

    @property
    def origin(self) -> str:
        """Where it learned, for a person: an agent's training scenario, a model's steps, or none."""
        if self.agent is not None:
            return f"trained on {self.agent.trained_on}"
        if self.record["kind"] == "model":
            return f"trained outside lkbench, {self.steps_trained} steps"
        return "not trained by lkbench"

    @property
    def default_name(self) -> str:
        """The name it is compared under without ``--name``; an agent's: ``agent:`` and its method, so that
        agents of one method and several seeds group as that method's seeds."""
        return f"{AGENT_PREFIX}{self.agent.method}" if self.agent is not None else default_name(self.spec)

    @property
    def default_seed(self) -> int:
        """The seed recorded without ``--seed``: an agent's training seed, else 0."""
        return self.agent.seed if self.agent is not None else 0

    def method(self, name: str) -> Method:
        """The row it is evaluated under, called ``name``."""
        return outside_method(name, self.observation, self.spec)

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space, scenario: str) -> None:
        """Refuse a declared space that is not the scenario's, naming both."""
        for what, declared, given in (
            ("observation", self.observation_space, observation_space),
            ("action", self.action_space, action_space),
        ):
            if declared is not None and declared != given:
                raise RunInputError(
                    f"--policy {self.spec}: its {what} space {declared} is not scenario {scenario}'s {given} "
                    "(allowed: a policy of this scenario's sensors, camera size and actions; --budget gives "
                    "the camera of lkbench run's budgets)"
                )

    def driver(self, action_space: spaces.Space) -> Any:
        """What :func:`~lkbench.protocol.evaluate` drives: a model with ``predict`` or a controller."""
        bounds = ActionBounds.of(action_space)
        if self.drive == "predict":
            return _BatchDriver(self.policy, bounds, self.spec, self.normalizer)
        return _SerialDriver(self.policy, self.drive == "controller", bounds, self.spec)


def is_factory(spec: str) -> bool:
    """Whether ``spec`` names ``package.module:factory`` (no file of that name exists; ``agent:`` names an agent)."""
    return bool(_FACTORY.match(spec)) and not Path(spec).exists() and not is_agent_spec(spec)


def default_name(spec: str) -> str:
    """The method name an outside policy is compared under without ``--name``: ``policy:`` and what it is,
    the factory's module and name (``policy:agents.make`` for ``mypackage.agents:make``) or the model file's
    folder and stem (``policy:run7-model`` for ``out/run7/model.zip``), so that two ``make``s or two
    ``model.zip``s do not share a name."""
    if is_factory(spec):
        module, _, factory = spec.rpartition(":")
        return f"policy:{module.rpartition('.')[2]}.{factory}"
    path = Path(spec).resolve()
    return f"policy:{path.parent.name}-{path.stem}" if path.parent.name else f"policy:{path.stem}"


def _algorithm(path: Path, algo: str | None) -> str:
    """``package.module:Class`` of the algorithm that loads the model file: ``algo``'s, or the file's."""
    if algo is not None:
        chosen = SB3_ALGORITHMS.get(algo.lower(), algo)
        if not _FACTORY.match(chosen):
            raise RunInputError(
                f"--algo: {algo!r} (allowed: {', '.join(SB3_ALGORITHMS)}, or package.module:Class of an algorithm)"
            )
        return chosen
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        module = str(data["policy_class"]["__module__"])
    except (zipfile.BadZipFile, KeyError, TypeError, ValueError, OSError) as exc:
        raise RunInputError(
            f"--policy {path}: not a stable-baselines3 model file ({_short(exc)}) (allowed: {ALLOWED_SPECS})"
        ) from None
    package, _, last = module.rpartition(".")
    algorithm = package.removeprefix("stable_baselines3.")
    if last == "policies" and package.startswith("stable_baselines3.") and algorithm in ("sac", "td3", "dqn"):
        return SB3_ALGORITHMS[algorithm]
    if module == "stable_baselines3.common.policies" and "clip_range" in data:
        return SB3_ALGORITHMS["ppo"]
    raise RunInputError(
        f"--policy {path}: the file does not say which algorithm saved it (its policy class is from {module}) "
        f"(allowed: --algo {', '.join(SB3_ALGORITHMS)}, or --algo package.module:Class)"
    )


def _import(path: str, flag: str) -> tuple[Any, Any]:
    """``(module, attribute)`` of ``module:attribute``, imported with the current folder searched first (as
    ``python -m`` does)."""
    module_name, _, attribute = path.partition(":")
    here = os.getcwd()
    added = here not in sys.path
    if added:
        sys.path.insert(0, here)
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever a module raises on import, it does not import
        raise RunInputError(
            f"{flag} {path}: {module_name} does not import ({_short(exc)}) (allowed: {ALLOWED_SPECS})"
        ) from None
    finally:
        if added:
            sys.path.remove(here)
    if not hasattr(module, attribute):
        raise RunInputError(f"{flag} {path}: module {module_name} has no {attribute!r} (allowed: {ALLOWED_SPECS})")
    return module, getattr(module, attribute)


def _read_normalizer(path: Path, space: spaces.Space | None, spec: str) -> Any:
    """VecNormalize statistics saved with ``VecNormalize.save``, checked against the model's observation space."""
    from stable_baselines3.common.vec_env import VecNormalize

    def load(file: Path) -> VecNormalize:
        with file.open("rb") as handle:
            stats = pickle.load(handle)  # what VecNormalize.load reads, without an environment to attach
        if not isinstance(stats, VecNormalize):
            raise TypeError(f"it holds a {type(stats).__name__}")
        return stats

    stats = read_model(path, load, "VecNormalize statistics file", "the file VecNormalize.save wrote in training")
    if stats.observation_space != space:
        raise RunInputError(
            f"--vecnormalize {path}: statistics of the observation space {stats.observation_space}, not the model's "
            f"{space} (allowed: the statistics saved with {spec})"
        )
    stats.training = False  # evaluation reads the statistics, never updates them
    return stats


def _load_model_file(path: Path, algo: str | None, vecnormalize: Path | None) -> OutsidePolicy:
    algorithm = _algorithm(path, algo)
    _, cls = _import(algorithm, "--algo")
    if not callable(getattr(cls, "load", None)):
        raise RunInputError(f"--algo {algorithm}: has no load() (allowed: a stable-baselines3 algorithm class)")
    model = read_model(
        path, lambda file: cls.load(file, device="cpu"), f"{algorithm} model", f"a model file {algorithm} saved"
    )
    normalizer = _read_normalizer(vecnormalize, model.observation_space, str(path)) if vecnormalize else None
    keys = observation_keys(model.observation_space)
    record = {
        "spec": str(path),
        "kind": "model",
        "drive": "predict",
        "file": str(path.resolve()),
        "sha256": file_sha256(path),
        "algo": algorithm,
        "vecnormalize": (
            {"file": str(vecnormalize.resolve()), "sha256": file_sha256(vecnormalize)} if vecnormalize else None
        ),
    }
    return OutsidePolicy(
        str(path),
        model,
        "predict",
        DEFAULT_OBSERVATION if keys is None else keys,
        model.observation_space,
        model.action_space,
        record,
        normalizer,
        steps_trained=int(getattr(model, "num_timesteps", 0)),
    )


def _drive_of(made: Any, spec: str) -> Drive:
    """How a factory's result is driven: ``predict``, or by how many positional arguments it takes."""
    if callable(getattr(made, "predict", None)):
        return "predict"
    if not callable(made):
        raise RunInputError(
            f"--policy {spec}: the factory returned a {type(made).__name__}, which has no predict() and is not "
            "callable (allowed: an object with predict(obs, deterministic=True), or a function obs -> action)"
        )
    try:
        parameters = list(inspect.signature(made).parameters.values())
    except (TypeError, ValueError):
        return "function"  # a signature Python cannot read: it is given the observation alone
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in parameters):
        return "function"
    positional = [p for p in parameters if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    required = sum(p.default is p.empty for p in positional)
    if required == 2:
        return "controller"
    if required <= 1 <= len(positional):
        return "function"
    raise RunInputError(
        f"--policy {spec}: the factory's result takes {required} positional arguments (allowed: obs, or obs and env)"
    )


def _load_factory(spec: str, observation: tuple[str, ...] | None) -> OutsidePolicy:
    module, factory = _import(spec, "--policy")
    if not callable(factory):
        raise RunInputError(f"--policy {spec}: a {type(factory).__name__}, not a callable (allowed: {ALLOWED_SPECS})")
    try:
        made = factory()
    except Exception as exc:  # noqa: BLE001 - the factory is the user's code: its failure is bad input
        raise RunInputError(f"--policy {spec}: the factory raised {_short(exc)}") from None
    drive = _drive_of(made, spec)
    declared = getattr(made, "observation_space", None)
    declared = declared if isinstance(declared, spaces.Space) else None
    action_space = getattr(made, "action_space", None)
    if observation is None:
        observation = observation_keys(declared) or DEFAULT_OBSERVATION
    if drive == "predict" and not observation:
        raise RunInputError(f"--observation none: {spec} has predict(), which needs observations (allowed: keys)")
    source = getattr(module, "__file__", None)
    record = {
        "spec": spec,
        "kind": "factory",
        "drive": drive,
        "file": str(Path(source).resolve()) if source else None,
        "sha256": file_sha256(Path(source)) if source else None,
    }
    return OutsidePolicy(
        spec,
        made,
        drive,
        observation,
        declared,
        action_space if isinstance(action_space, spaces.Space) else None,
        record,
    )


def _load_agent(spec: str) -> OutsidePolicy:
    """A shipped or exported agent (``agent:NAME``, ``agent:PATH.json``), driven as the built-in learners are."""
    card = agent_card(spec)
    policy = load_agent(card)
    record = {
        "spec": spec,
        "kind": "agent",
        "drive": "predict",
        "file": str(card.path.resolve()),
        "sha256": card.weights_sha256,
        "agent": card.name,
    }
    return OutsidePolicy(
        spec,
        policy,
        "predict",
        card.observation,
        policy.observation_space,
        policy.action_space,
        record,
        agent=card,
        steps_trained=card.steps,
    )


def load_outside_policy(
    spec: str, algo: str | None = None, vecnormalize: Path | None = None, observation: tuple[str, ...] | None = None
) -> OutsidePolicy:
    """Load ``spec`` (see the module's docstring); :class:`RunInputError` naming what is wrong and what is allowed.

    :param algo: the algorithm of a model file (default: the file says, or it is refused).
    :param vecnormalize: a model file's VecNormalize statistics.
    :param observation: the keys a ``module:factory`` policy observes (default: its declared space's, else
        :data:`DEFAULT_OBSERVATION`); ``()`` for a controller that reads only the simulator.
    """
    path = Path(spec)
    if is_agent_spec(spec):
        refused = [flag for flag, given in (("--algo", algo), ("--vecnormalize", vecnormalize)) if given]
        refused += ["--observation"] * (observation is not None)
        if refused:
            raise RunInputError(
                f"{', '.join(refused)}: not for an agent (its card says how it is loaded and what it observes; "
                f"got {spec})"
            )
        return _load_agent(spec)
    if path.is_file():
        if observation is not None:
            raise RunInputError("--observation: only for a module:factory policy (a model file observes its space's)")
        return _load_model_file(path, algo, Path(vecnormalize) if vecnormalize else None)
    if is_factory(spec):
        refused = [flag for flag, given in (("--algo", algo), ("--vecnormalize", vecnormalize)) if given]
        if refused:
            raise RunInputError(f"{', '.join(refused)}: only for a model file (got the factory {spec})")
        return _load_factory(spec, observation)
    if path.is_dir():
        what = "a folder"
    elif path.suffix or os.sep in spec:
        what = "no such file"
    else:
        what = "neither a file nor package.module:factory"
    raise RunInputError(f"--policy: {spec}: {what} (allowed: {ALLOWED_SPECS}, or agent:NAME of lkbench agents)")


def reload_policy(config: dict[str, Any], run: RunFolder) -> OutsidePolicy:
    """The outside policy a run folder recorded, loaded again to drive another scenario or more trials:
    the folder's copy of the model file, or the factory imported again; a file whose SHA-256 is not the
    recorded one is refused."""
    record = config["policy"]
    if record["kind"] == "model":
        files = [(run.model_path, record["sha256"])]
        if record.get("vecnormalize"):
            files.append((run.vecnormalize_path, record["vecnormalize"]["sha256"]))
        for path, recorded in files:
            if path.is_file() and file_sha256(path) != recorded:
                raise RunInputError(
                    f"{path}: not the file evaluated (SHA-256 {file_sha256(path)[:12]}..., recorded "
                    f"{recorded[:12]}...) (allowed: the folder as lkbench eval --policy wrote it)"
                )
        vecnormalize = run.vecnormalize_path if record.get("vecnormalize") else None
        return _load_model_file(run.model_path, record["algo"], vecnormalize)
    if record["kind"] == "agent":
        # A shipped agent by its name (the catalogue's place differs between installs), an exported one by its file.
        shipped = not record["spec"].endswith(".json") and "/" not in record["spec"]
        policy = _load_agent(record["spec"] if shipped else f"{AGENT_PREFIX}{record['file']}")
        return _unchanged(policy, record, run, "its weights", "the agent")
    policy = _load_factory(record["spec"], tuple(config["observation"]))
    return _unchanged(policy, record, run, f"its module {policy.record['file']}", "the module")


def _unchanged(policy: OutsidePolicy, record: dict[str, Any], run: RunFolder, what: str, thing: str) -> OutsidePolicy:
    """``policy`` if its file's SHA-256 is the one ``record`` holds, else a refusal naming ``what`` changed."""
    if policy.record["sha256"] != record["sha256"]:
        raise RunInputError(
            f"--policy {record['spec']}: {what} changed since {run.path} was evaluated "
            f"(SHA-256 {str(policy.record['sha256'])[:12]}..., recorded {str(record['sha256'])[:12]}...) "
            f"(allowed: {thing} as it was, or a new lkbench eval --policy)"
        )
    return policy
