"""``lkbench scenario validate | preview | levels | reward-profile`` and ``lkbench scenarios``.

Light to import: ``scenarios``, ``levels`` and every ``--help`` here load no highway-env; the
pictures and the reward profile (highway-env, matplotlib) are imported by the actions that draw them.
"""

from __future__ import annotations

import argparse
import sys

import yaml

from lkbench.atomic import json_text
from lkbench.cli.common import UsageError, split
from lkbench.levels import TEST_LEVELS, check_level, held_out, level_scenario
from lkbench.output_paths import check_output_file
from lkbench.scenario import Scenario, ScenarioError, load_scenario, shipped_scenarios

__all__ = ["OPTIONS"]


def _cmd_validate(args) -> int:
    from lkbench.reward_profile import off_centre_warnings  # highway-env: once a file has loaded

    problems = []
    for file in args.files:
        try:
            scenario = load_scenario(file)
            if scenario.family is not None:
                varied = [name for name, value in scenario.family if value and name != "hold_out"]
                held = f", {len(scenario.family.hold_out)} combination(s) held out of training" * bool(
                    scenario.family.hold_out
                )
                print(f"{file}: ok ({scenario.name}, a family: {', '.join(varied) or 'nothing'} vary by level{held})")
            else:
                print(
                    f"{file}: ok ({scenario.name}, {scenario.road.length_m:.0f} m, {scenario.road.lanes} lanes, "
                    f"{scenario.traffic.vehicles} vehicles)"
                )
        except ScenarioError as exc:
            problems.extend(exc.problems)
            continue
        for line in off_centre_warnings(scenario, file):
            print(line, file=sys.stderr)
    for line in problems:
        print(line, file=sys.stderr)
    return 2 if problems else 0


def _one_level(scenario: Scenario, level: int | None) -> Scenario:
    """``scenario``, or for a family its level ``level`` (default test level 0); ``--level`` only for a family."""
    if scenario.family is None:
        if level is not None:
            raise UsageError(f"--level: {scenario.name} is not a scenario family (allowed: a scenario with family)")
        return scenario
    return level_scenario(scenario, 0 if level is None else check_level(level))


def _cmd_preview(args) -> int:
    from lkbench.preview import draw_preview  # matplotlib, highway-env

    scenario = _one_level(load_scenario(args.file), args.level)
    out = draw_preview(scenario, check_output_file(args.output, "-o", (".png",), args.replace), seed=args.seed)
    print(f"wrote {out}" + (f" ({scenario.name})" if args.level is not None else ""))
    return 0


def _cmd_levels(args) -> int:
    family = load_scenario(args.file)
    if family.family is None:
        raise UsageError(f"{args.file}: not a scenario family (allowed: a scenario with a family section)")
    levels = split(args.levels, int, "LEVELS") or []
    documents = []
    for level in levels:
        concrete = level_scenario(family, check_level(level, "LEVELS"))
        held = held_out(family, level)
        if level < TEST_LEVELS:
            what = "a test level" + ", of a combination held out of training" * held
        else:
            what = (
                "in the training range, held out of it (a family.hold_out combination)" if held else "a training level"
            )
        plain = concrete.model_dump(mode="json", exclude_none=True)  # no `straight: null` beside every arc
        documents.append(f"# level {level}: {what}\n" + yaml.safe_dump(plain, sort_keys=False))
    print("---\n".join(documents), end="")
    return 0


def _cmd_reward_profile(args) -> int:
    from lkbench.reward_profile import draw_reward_profile, profile_summary, reward_profile  # highway-env

    scenario = load_scenario(args.file)
    output = check_output_file(args.output, "-o", (".png",), args.replace)
    profiles = reward_profile(scenario)
    out = draw_reward_profile(scenario, profiles, output)
    summary = profile_summary(profiles)
    if args.json:
        print(json_text(summary))
        return 0
    for lane, facts in summary["lanes"].items():
        print(
            f"lane {lane}: best offset {facts['best_offset_m']:+.2f} m ({facts['robust_best_offset_m']:+.2f} m for a "
            f"car wandering +-{summary['wander_std_m']:g} m), reward {facts['best_reward']:.3f} at best, "
            f"{facts['centre_reward']:.3f} on the centre, LiDAR minimum {facts['centre_lidar_min_m']:.2f} m there"
        )
    print(f"wrote {out}")
    return 0


def _cmd_scenarios(args) -> int:
    shipped = shipped_scenarios()
    width = max(map(len, shipped))  # the names in one column, the longest one included
    for name, scenario in shipped.items():
        print(f"{name:<{width}}  {scenario.description}")
    return 0


def _scenario_options(scenario: argparse.ArgumentParser) -> None:
    scenario_cmds = scenario.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    validate = scenario_cmds.add_parser("validate", help="check scenario files; exit 2 on any problem")
    validate.add_argument("files", nargs="+", metavar="FILE")
    validate.set_defaults(func=_cmd_validate)
    preview = scenario_cmds.add_parser("preview", help="draw the road, traffic and start poses to a PNG")
    preview.add_argument("file", metavar="FILE")
    preview.add_argument("-o", "--output", required=True, metavar="OUT.png")
    preview.add_argument("--seed", type=int, default=0, help="seed of the traffic drawn")
    preview.add_argument("--replace", action="store_true", help="overwrite OUT.png if it exists")
    preview.add_argument("--level", type=int, help="a scenario family's level to draw (default: test level 0)")
    preview.set_defaults(func=_cmd_preview)
    levels = scenario_cmds.add_parser("levels", help="print a scenario family's levels as plain scenarios (YAML)")
    levels.add_argument("file", metavar="FAMILY")
    levels.add_argument("levels", metavar="LEVELS", help="comma-separated level seeds, e.g. 0,1,100000")
    levels.set_defaults(func=_cmd_levels)
    profile = scenario_cmds.add_parser(
        "reward-profile", help="plot the reward and its terms against lateral offset, per lane"
    )
    profile.add_argument("file", metavar="FILE")
    profile.add_argument("-o", "--output", required=True, metavar="OUT.png")
    profile.add_argument("--json", action="store_true", help="print one JSON object: each lane's best offset")
    profile.add_argument("--replace", action="store_true", help="overwrite OUT.png if it exists")
    profile.set_defaults(func=_cmd_reward_profile)


def _scenarios_options(listing: argparse.ArgumentParser) -> None:
    listing.set_defaults(func=_cmd_scenarios)


OPTIONS = {"scenario": _scenario_options, "scenarios": _scenarios_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
