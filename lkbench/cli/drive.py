"""``lkbench drive``: a non-learning controller (pid, pid-sensors, random) over a few episodes, their metrics."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from baselines.classical import random_controller
from baselines.registry import METHODS
from lkbench.atomic import json_text
from lkbench.cli.common import UsageError, print_metrics
from lkbench.env import LaneKeepingEnv
from lkbench.evaluation import run_episodes
from lkbench.levels import TrialLevels
from lkbench.output_paths import check_output_file
from lkbench.scenario import Scenario, load_scenario
from lkbench.video import EpisodeRecorder

__all__ = ["OPTIONS"]


def _controller(name: str, seed: int, scenario: Scenario) -> Callable:
    return random_controller(seed) if name == "random" else METHODS[name].build_controller(scenario)


def _cmd_drive(args) -> int:
    scenario = load_scenario(args.scenario)
    if args.episodes < 1:
        raise UsageError(f"--episodes: {args.episodes} (allowed: >= 1)")
    if args.video:
        check_output_file(args.video, "--video", (".mp4",), args.replace)
    # On a family, episode i drives test level i.
    levels = TrialLevels(args.seed) if scenario.family is not None else None
    env = LaneKeepingEnv(scenario, render_mode="rgb_array" if args.video else None, levels=levels)
    recorder = EpisodeRecorder(Path(args.video), fps=scenario.episode.policy_hz) if args.video else None
    rollout = run_episodes(
        env,
        _controller(args.controller, args.seed, scenario),
        args.episodes,
        args.seed,
        on_step=recorder.on_step if recorder else None,
    )
    metrics = rollout.metrics()
    if recorder:
        recorder.close()
    if args.json:
        print(json_text(metrics))
    else:
        print_metrics(f"{args.controller} on {scenario.name}: {args.episodes} episode(s), seed {args.seed}", metrics)
        reasons = rollout.episodes["end_reason"].value_counts().to_dict()
        print(f"  episode ends: {reasons}")
        if recorder:
            print(f"wrote {recorder.path} ({recorder.frames} frames of episode 0)")
    return 0


def _drive_options(drive: argparse.ArgumentParser) -> None:
    drive.add_argument("--controller", choices=["pid", "pid-sensors", "random"], default="pid")
    drive.add_argument(
        "--scenario",
        default="curved-traffic",
        metavar="FILE",
        help="scenario file or shipped name (default curved-traffic)",
    )
    drive.add_argument("--episodes", type=int, default=5)
    drive.add_argument("--seed", type=int, default=0)
    drive.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    drive.add_argument("--video", metavar="OUT.mp4", help="write an MP4 of the camera during the first episode")
    drive.add_argument("--replace", action="store_true", help="overwrite OUT.mp4 if it exists")
    drive.set_defaults(func=_cmd_drive)


OPTIONS = {"drive": _drive_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
