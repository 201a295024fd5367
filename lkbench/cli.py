"""The ``lkbench`` command line: parse arguments, call one function, print. No logic lives here.

Exit codes: 0 success, 2 bad input (a message, never a traceback), 1 an internal failure.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence

from lkbench.scenario import ScenarioError, load_scenario, shipped_scenarios

__all__ = ["main"]


class UsageError(Exception):
    """Bad input found after parsing: printed as one line, exit 2."""


def _print_metrics(title: str, metrics: dict) -> None:
    print(title)
    for key, value in metrics.items():
        shown = f"{value:.4f}" if isinstance(value, float) else str(value)
        print(f"  {key:<20} {shown}")


def _cmd_validate(args) -> int:
    problems = []
    for file in args.files:
        try:
            scenario = load_scenario(file)
            print(f"{file}: ok ({scenario.name}, {scenario.road.length_m:.0f} m, {scenario.road.lanes} lanes, "
                  f"{scenario.traffic.vehicles} vehicles)")
        except ScenarioError as exc:
            problems.extend(exc.problems)
    for line in problems:
        print(line, file=sys.stderr)
    return 2 if problems else 0


def _cmd_preview(args) -> int:
    from lkbench.preview import draw_preview

    scenario = load_scenario(args.file)
    out = draw_preview(scenario, Path(args.output), seed=args.seed)
    print(f"wrote {out}")
    return 0


def _cmd_scenarios(args) -> int:
    for name, scenario in shipped_scenarios().items():
        print(f"{name:<20} {scenario.description}")
    return 0


def _controller(name: str, seed: int) -> Callable:
    from baselines.classical import LaneKeepingAssistant, random_controller

    return LaneKeepingAssistant() if name == "pid" else random_controller(seed)


def _cmd_drive(args) -> int:
    from lkbench.env import LaneKeepingEnv
    from lkbench.evaluation import run_episodes

    scenario = load_scenario(args.scenario)
    if args.episodes < 1:
        raise UsageError(f"--episodes: {args.episodes} (allowed: >= 1)")
    env = LaneKeepingEnv(scenario, render_mode="rgb_array" if args.video else None)
    recorder = None
    if args.video:
        from lkbench.video import EpisodeRecorder

        recorder = EpisodeRecorder(Path(args.video), fps=scenario.episode.policy_hz)
    rollout = run_episodes(env, _controller(args.controller, args.seed), args.episodes, args.seed,
                           on_step=recorder.on_step if recorder else None)
    metrics = rollout.metrics()
    if recorder:
        recorder.close()
    if args.json:
        print(json.dumps(metrics))
    else:
        _print_metrics(f"{args.controller} on {scenario.name}: {args.episodes} episode(s), seed {args.seed}", metrics)
        reasons = rollout.episodes["end_reason"].value_counts().to_dict()
        print(f"  episode ends: {reasons}")
        if recorder:
            print(f"wrote {recorder.path} ({recorder.frames} frames of episode 0)")
    return 0


def _cmd_methods(args) -> int:
    from baselines.registry import METHODS

    for name, method in METHODS.items():
        print(f"{name:<22} {method.summary}")
    return 0


def _cmd_run(args) -> int:
    import time

    from baselines.registry import UnknownMethod
    from lkbench.runner import RunInputError, execute_run, plan_run

    scenario = load_scenario(args.scenario)
    try:
        plan = plan_run(args.method, scenario, steps=args.steps, seed=args.seed, budget=args.budget,
                        captioner=args.captioner, device=args.device, n_envs=args.n_envs, overrides=args.set, command=tuple(sys.argv))
    except (RunInputError, UnknownMethod) as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out or f"runs/{plan.scenario.name}__{plan.method.name}__{plan.seed}__{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        result = execute_run(plan, out, show_progress=not args.json)
    except RunInputError as exc:
        raise UsageError(str(exc)) from None
    metrics = {k: v for k, v in result.items() if k != "ci95"}
    if args.json:
        print(json.dumps(result))
    else:
        _print_metrics(f"{plan.method.name} on {plan.scenario.name}: {plan.steps if plan.method.trains else 0} "
                       f"training steps, seed {plan.seed}, {plan.eval_trials} evaluation trials", metrics)
        print(f"wrote {out}")
    return 0


def _cmd_eval(args) -> int:
    from lkbench.runner import RunInputError, evaluate_run

    other = load_scenario(args.scenario) if args.scenario else None
    try:
        result = evaluate_run(Path(args.run), trials=args.trials, other=other)
    except RunInputError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(result))
    else:
        metrics = {k: v for k, v in result.items() if k != "ci95"}
        _print_metrics(f"{result['method']} (trained on {result['trained_on']}) on {result['scenario']}: "
                       f"{result['trials']} trials", metrics)
    return 0


def _cmd_show(args) -> int:
    from lkbench.compare import metrics_table

    try:
        print(metrics_table([Path(d) for d in args.runs]))
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _cmd_bench(args) -> int:
    from lkbench import bench

    result = bench.run(args.what, scenario=load_scenario(args.scenario), seconds=args.seconds, method=args.method)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:<28} {value:.4g}" if isinstance(value, float) else f"{key:<28} {value}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``lkbench`` command."""
    parser = argparse.ArgumentParser(prog="lkbench", description="Lane-keeping benchmark on highway-env.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    scenario = commands.add_parser("scenario", help="validate or preview scenario files")
    scenario_cmds = scenario.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    validate = scenario_cmds.add_parser("validate", help="check scenario files; exit 2 on any problem")
    validate.add_argument("files", nargs="+", metavar="FILE")
    validate.set_defaults(func=_cmd_validate)
    preview = scenario_cmds.add_parser("preview", help="draw the road, traffic and start poses to a PNG")
    preview.add_argument("file", metavar="FILE")
    preview.add_argument("-o", "--output", required=True, metavar="OUT.png")
    preview.add_argument("--seed", type=int, default=0, help="seed of the traffic drawn")
    preview.set_defaults(func=_cmd_preview)

    listing = commands.add_parser("scenarios", help="list the shipped scenarios")
    listing.set_defaults(func=_cmd_scenarios)

    drive = commands.add_parser("drive", help="drive with a non-learning controller and report the metrics")
    drive.add_argument("--controller", choices=["pid", "random"], default="pid")
    drive.add_argument("--scenario", default="curved-traffic", metavar="FILE",
                       help="scenario file or shipped name (default curved-traffic)")
    drive.add_argument("--episodes", type=int, default=5)
    drive.add_argument("--seed", type=int, default=0)
    drive.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    drive.add_argument("--video", metavar="OUT.mp4", help="write an MP4 of the camera during the first episode")
    drive.set_defaults(func=_cmd_drive)

    methods = commands.add_parser("methods", help="list the methods `run` accepts")
    methods.set_defaults(func=_cmd_methods)

    run = commands.add_parser("run", help="train a method, save it, evaluate it: writes a run folder")
    run.add_argument("--method", required=True, metavar="M", help="see `lkbench methods`")
    run.add_argument("--scenario", default="curved-traffic", metavar="FILE")
    run.add_argument("--budget", default="smoke", metavar="smoke|quick|paper",
                     help="preset of steps, camera size and evaluation trials (default smoke)")
    run.add_argument("--steps", type=int, help="training steps (default: the budget's)")
    run.add_argument("--seed", type=int, help="training seed (default: drawn and printed)")
    run.add_argument("--out", metavar="DIR", help="run folder (default runs/SCENARIO__METHOD__SEED__TIME)")
    run.add_argument("--captioner", metavar="template|blip", help="override the scenario's semantic.captioner")
    run.add_argument("--device", default="auto", metavar="auto|cpu|cuda")
    run.add_argument("--n-envs", type=int, default=1, dest="n_envs", help="parallel environments")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a method setting (learning_rate=1e-4) or a scenario field (scenario.traffic.vehicles=4)")
    run.add_argument("--json", action="store_true", help="print one JSON object (eval.json) and no progress bar")
    run.set_defaults(func=_cmd_run)

    evaluate = commands.add_parser("eval", help="re-evaluate a finished run (on its scenario or another)")
    evaluate.add_argument("run", metavar="DIR")
    evaluate.add_argument("--trials", type=int, default=100)
    evaluate.add_argument("--scenario", metavar="OTHER", help="drive the trained model on another scenario; "
                          "results go beside the run's own as eval-NAME.json")
    evaluate.add_argument("--json", action="store_true")
    evaluate.set_defaults(func=_cmd_eval)

    show = commands.add_parser("show", help="the metrics of finished run folders side by side (95% intervals)")
    show.add_argument("runs", nargs="+", metavar="DIR")
    show.set_defaults(func=_cmd_show)

    bench = commands.add_parser("bench", help="measure speeds, side by side in one run")
    bench.add_argument("what", choices=["env", "lane-detector", "train", "semantic"])
    bench.add_argument("--method", default="blip-fuseppo", help="the method `bench train` trains")
    bench.add_argument("--scenario", default="curved-traffic", metavar="FILE")
    bench.add_argument("--seconds", type=float, default=5.0, help="time spent on each measured side")
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``lkbench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    except UsageError as exc:
        print(f"lkbench {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
