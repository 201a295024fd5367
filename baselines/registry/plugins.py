"""Method plugins: a package adds its own :class:`~baselines.registry.methods.Method` by declaring an entry
point in the group :data:`ENTRY_POINT_GROUP` that loads one (or a callable returning one). :func:`plugins`
loads and checks them once per process and says why a broken one did not load; :func:`all_methods` and
:func:`get_method` see the built-in rows and the plugins' alike.
"""

from __future__ import annotations

import difflib
import functools
import re
from dataclasses import dataclass
from importlib import metadata
from typing import Any, get_args

from baselines.registry.methods import METHODS, OBSERVATION_KEYS, Method
from baselines.registry.settings import LearnerSettings
from lkbench.errors import InputError
from lkbench.scenario import Reward

__all__ = ["UnknownMethod", "ENTRY_POINT_GROUP", "Plugin", "plugins", "all_methods", "get_method"]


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
