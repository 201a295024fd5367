"""``lkbench methods``: the methods ``run`` accepts, built in and from plugins (light: no torch)."""

from __future__ import annotations

import argparse
import sys

from baselines.registry import CAPS_SETTINGS, METHODS, CAPSSettings, all_methods, plugins

__all__ = ["OPTIONS"]


def _cmd_methods(args) -> int:
    origin = {p.name: f" (plugin: {p.distribution})" for p in plugins() if p.method is not None}
    for name, method in all_methods().items():
        print(f"{name:<22} {method.summary}{origin.get(name, '')}")
        if not args.verbose:
            continue
        print(f"{'':<22} observes {', '.join(method.observation) or 'ground truth'}; reward {method.reward_variant}")
        if method.learner is None:
            continue
        settings = method.resolve_settings({})
        defaults = settings.model_dump(mode="json")
        print(f"{'':<22} settings: {' '.join(f'{key}={value}' for key, value in defaults.items())}")
        if isinstance(settings, CAPSSettings):
            for key in CAPS_SETTINGS:
                print(f"{'':<22} {key}={defaults[key]}: {CAPSSettings.model_fields[key].description}")
        learner = method.learner
        for departure in learner.departures:
            print(
                f"{'':<22} departs from {learner.departs_from}: {departure.setting}={defaults[departure.setting]} "
                f"(was {departure.original}): {departure.reason}"
            )
        original = " ".join(f"--set {key}={value}" for key, value in learner.original_settings().items())
        if original:
            print(f"{'':<22} back to {learner.departs_from}: {original}")
    for plugin in plugins():
        if plugin.method is None:
            shadowed = " (the built-in one is listed)" if plugin.name in METHODS else ""
            print(
                f"lkbench methods: plugin {plugin.name} ({plugin.value} from {plugin.distribution}) not loaded: "
                f"{plugin.error}{shadowed}",
                file=sys.stderr,
            )
    return 0


def _methods_options(methods: argparse.ArgumentParser) -> None:
    methods.add_argument(
        "--verbose", action="store_true", help="their observations, default settings and departures from the paper"
    )
    methods.set_defaults(func=_cmd_methods)


OPTIONS = {"methods": _methods_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
