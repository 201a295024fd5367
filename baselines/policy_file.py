"""A trained stable-baselines3 policy as a compact file pair: how to rebuild its network (JSON) and its weights.

The record (:func:`describe_policy`) names the policy's class and holds its constructor parameters as
JSON: spaces (``Dict`` of ``Box``) as their bounds, shape and dtype, classes (the feature extractor,
the activation, the optimiser) as ``module:qualname``, the rest as they are. The weights are the
policy's ``state_dict`` saved by ``torch.save`` and read back with ``weights_only=True``, so reading
them runs no pickled code. Neither holds an optimiser's state, a replay buffer, a rollout buffer or the
target networks of an off-policy learner (TD3, DDPG, SAC): only what acting (and fine-tuning from these
weights) needs; a rebuilt policy's target networks start as copies of its online ones, as a new one's do.
"""

from __future__ import annotations

import importlib
import inspect
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

__all__ = ["describe_policy", "rebuild_policy", "policy_weights", "PolicyFileError"]

_SKIPPED = frozenset({"lr_schedule"})
"""Constructor parameters not recorded: the learning-rate schedule is training's (a constant stands in)."""
_TARGETS = {"actor_target": "actor", "critic_target": "critic"}
"""stable-baselines3's target networks and the online network each one lags behind: read by training alone
(the critic's bootstrap targets), so not exported; half of a DDPG policy's weights."""


def _network(key: str) -> str:
    """The sub-network a ``state_dict`` key belongs to (``actor_target.mu.0.weight``: ``actor_target``)."""
    return key.split(".")[0]


class PolicyFileError(ValueError):
    """A record or weights file that does not rebuild a policy; the message says what is wrong."""


def _class_path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _imported(path: str) -> type:
    module, _, name = path.partition(":")
    try:
        found: Any = importlib.import_module(module)
        for part in name.split("."):
            found = getattr(found, part)
    except (ImportError, AttributeError) as exc:
        raise PolicyFileError(f"class {path} does not import ({type(exc).__name__}: {exc})") from None
    if not isinstance(found, type):
        raise PolicyFileError(f"{path} is a {type(found).__name__}, not a class")
    return found


def _bound(values: np.ndarray) -> Any:
    """A Box bound as JSON: one number when every entry is the same, else the nested list; +-inf as text."""
    flat = values.ravel()
    if flat.size and np.all(flat == flat[0]):
        values = flat[0]
    return np.vectorize(lambda v: v.item() if np.isfinite(v) else str(v), otypes=[object])(values).tolist()


def _unbound(value: Any, dtype: np.dtype) -> np.ndarray:
    """A bound :func:`_bound` wrote, as an array of ``dtype`` (text back to +-inf)."""
    numbers = np.vectorize(lambda v: float(v) if isinstance(v, str) else v, otypes=[object])(np.asarray(value, object))
    return np.asarray(numbers.tolist(), dtype=dtype)


def _encode(value: Any, where: str) -> Any:
    """A constructor parameter as JSON (see the module's docstring); anything else is refused, naming it."""
    if isinstance(value, spaces.Dict):
        return {"space": "Dict", "spaces": [[key, _encode(space, f"{where}.{key}")] for key, space in value.items()]}
    if isinstance(value, spaces.Box):
        return {
            "space": "Box",
            "low": _bound(value.low),
            "high": _bound(value.high),
            "shape": list(value.shape),
            "dtype": value.dtype.name,
        }
    if isinstance(value, type):
        return {"class": _class_path(value)}
    if isinstance(value, dict):
        return {"dict": {str(key): _encode(item, f"{where}.{key}") for key, item in value.items()}}
    if isinstance(value, list | tuple):
        return [_encode(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise PolicyFileError(f"{where}: a {type(value).__name__} has no JSON form (allowed: spaces, classes, values)")


def _decode(value: Any) -> Any:
    if isinstance(value, list):
        return [_decode(item) for item in value]
    if not isinstance(value, dict):
        return value
    if value.get("space") == "Dict":
        return spaces.Dict({key: _decode(space) for key, space in value["spaces"]})
    if value.get("space") == "Box":
        dtype, shape = np.dtype(value["dtype"]), tuple(value["shape"])
        low, high = (np.broadcast_to(_unbound(value[end], dtype), shape) for end in ("low", "high"))
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if "class" in value:
        return _imported(value["class"])
    if "dict" in value:
        return {key: _decode(item) for key, item in value["dict"].items()}
    raise PolicyFileError(f"an entry {sorted(value)} is none of space, class or dict")


def describe_policy(policy: BasePolicy) -> dict[str, Any]:
    """How to rebuild ``policy``'s network: ``{"class": "module:Class", "parameters": {...}}``, JSON only.

    :param policy: a stable-baselines3 policy (``model.policy``).
    :raises PolicyFileError: a constructor parameter with no JSON form.
    """
    parameters = {
        key: _encode(value, key) for key, value in policy._get_constructor_parameters().items() if key not in _SKIPPED
    }
    return {"class": _class_path(type(policy)), "parameters": parameters}


def policy_weights(policy: BasePolicy) -> bytes:
    """``policy``'s ``state_dict`` as the bytes of a ``torch.save`` file (the same bytes for the same weights),
    without its target networks.

    :raises PolicyFileError: a floating-point weight that is not float32 (exact results need the weights as trained).
    """
    state = {key: value for key, value in policy.state_dict().items() if _network(key) not in _TARGETS}
    other = sorted({str(t.dtype) for t in state.values() if t.is_floating_point() and t.dtype != torch.float32})
    if other:
        raise PolicyFileError(f"weights of dtype {', '.join(other)} (allowed: float32)")
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.getvalue()


def _constant_schedule(_progress: float) -> float:
    return 0.0


def rebuild_policy(record: dict[str, Any], weights: Path) -> BasePolicy:
    """The policy :func:`describe_policy` described, with the weights of the file ``weights``, in eval mode.

    The network is built under a forked torch random state (its initial weights are drawn, then replaced),
    so loading a policy leaves the caller's random stream where it was.

    :raises PolicyFileError: a class that does not import, parameters it does not take, a weights file that
        is not a ``state_dict`` of exactly this network's tensors (less its target networks, or with them).
    """
    cls = _imported(str(record.get("class")))
    if not issubclass(cls, BasePolicy):
        raise PolicyFileError(f"{record.get('class')} is not a stable-baselines3 policy")
    parameters = {key: _decode(value) for key, value in dict(record.get("parameters") or {}).items()}
    if "lr_schedule" in inspect.signature(cls).parameters:
        parameters["lr_schedule"] = _constant_schedule
    with torch.random.fork_rng(devices=[]):
        try:
            policy = cls(**parameters)
        except Exception as exc:  # noqa: BLE001 - whatever a class raises on parameters it does not take
            raise PolicyFileError(f"{record.get('class')} does not build ({type(exc).__name__}: {exc})") from None
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever torch raises on a damaged file, it is not readable
        raise PolicyFileError(f"not a readable weights file ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise PolicyFileError(f"holds a {type(state).__name__}, not a state_dict")
    try:
        keys = policy.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise PolicyFileError(f"not this network's weights ({' '.join(str(exc).split())[:300]})") from None
    missing = [key for key in keys.missing_keys if _network(key) not in _TARGETS]
    for problem, names in (("missing", missing), ("unexpected", keys.unexpected_keys)):
        if names:
            shown = ", ".join(names[:3])
            raise PolicyFileError(f"not this network's weights ({len(names)} tensors {problem}: {shown})")
    for target in {_network(key) for key in keys.missing_keys} & _TARGETS.keys():
        getattr(policy, target).load_state_dict(getattr(policy, _TARGETS[target]).state_dict())
    policy.set_training_mode(False)
    return policy
