"""The ``lkbench`` command line: parse arguments, call one function, print. No logic lives here.

Exit codes: 0 success, 2 bad input (a message, never a traceback), 1 an internal failure.
Each command imports what it needs when it runs, so that ``lkbench scenarios`` or ``validate``
start without torch.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import yaml

from lkbench.errors import InputError, InputProblems
from lkbench.levels import TEST_LEVELS, TrialLevels, check_level, held_out, level_scenario
from lkbench.output_paths import check_output_file, check_output_folder
from lkbench.scenario import Scenario, ScenarioError, load_scenario, shipped_scenarios
from lkbench.stopping import sigterm_interrupts

__all__ = ["main"]


class UsageError(InputError):
    """Bad input found after parsing: printed as one line, exit 2."""


def _flat(result: dict, prefix: str = "") -> dict:
    """Nested results as one level, keys joined by dots (``bev.curved-clear.static_error_m``)."""
    flat: dict = {}
    for key, value in result.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _print_metrics(title: str, metrics: dict) -> None:
    print(title)
    width = max(map(len, metrics), default=0)  # the longest name sets the column: the values stay in line
    for key, value in metrics.items():
        shown = f"{value:.4f}" if isinstance(value, float) else str(value)
        print(f"  {key:<{width}} {shown}")


def _cmd_validate(args) -> int:
    from lkbench.reward_profile import off_centre_warnings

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
    from lkbench.preview import draw_preview

    scenario = _one_level(load_scenario(args.file), args.level)
    out = draw_preview(scenario, check_output_file(args.output, "-o", (".png",), args.replace), seed=args.seed)
    print(f"wrote {out}" + (f" ({scenario.name})" if args.level is not None else ""))
    return 0


def _cmd_levels(args) -> int:
    family = load_scenario(args.file)
    if family.family is None:
        raise UsageError(f"{args.file}: not a scenario family (allowed: a scenario with a family section)")
    levels = _split(args.levels, int, "LEVELS") or []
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
    from lkbench.reward_profile import draw_reward_profile, profile_summary, reward_profile

    scenario = load_scenario(args.file)
    output = check_output_file(args.output, "-o", (".png",), args.replace)
    profiles = reward_profile(scenario)
    out = draw_reward_profile(scenario, profiles, output)
    summary = profile_summary(profiles)
    if args.json:
        print(json.dumps(summary))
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
    for name, scenario in shipped_scenarios().items():
        print(f"{name:<20} {scenario.description}")
    return 0


def _controller(name: str, seed: int, scenario) -> Callable:
    from baselines.classical import random_controller
    from baselines.registry import METHODS

    return random_controller(seed) if name == "random" else METHODS[name].build_controller(scenario)


def _cmd_drive(args) -> int:
    from lkbench.env import LaneKeepingEnv
    from lkbench.evaluation import run_episodes

    scenario = load_scenario(args.scenario)
    if args.episodes < 1:
        raise UsageError(f"--episodes: {args.episodes} (allowed: >= 1)")
    if args.video:
        check_output_file(args.video, "--video", (".mp4",), args.replace)
    # On a family, episode i drives test level i.
    levels = TrialLevels(args.seed) if scenario.family is not None else None
    env = LaneKeepingEnv(scenario, render_mode="rgb_array" if args.video else None, levels=levels)
    recorder = None
    if args.video:
        from lkbench.video import EpisodeRecorder

        recorder = EpisodeRecorder(Path(args.video), fps=scenario.episode.policy_hz)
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
        print(json.dumps(metrics))
    else:
        _print_metrics(f"{args.controller} on {scenario.name}: {args.episodes} episode(s), seed {args.seed}", metrics)
        reasons = rollout.episodes["end_reason"].value_counts().to_dict()
        print(f"  episode ends: {reasons}")
        if recorder:
            print(f"wrote {recorder.path} ({recorder.frames} frames of episode 0)")
    return 0


def _cmd_methods(args) -> int:
    from baselines.registry import CAPS_SETTINGS, METHODS, CAPSSettings, all_methods, plugins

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


def _cmd_run(args) -> int:
    import time

    from lkbench.plan import plan_run
    from lkbench.run_folder import RunFolder

    if args.resume:
        return _resume_run(args)
    if args.method is None:
        raise UsageError("--method is required (or --resume DIR)")
    if args.out:
        RunFolder(args.out).check_new()  # before planning, which may draw and print a seed
    scenario = load_scenario(args.scenario)
    plan = plan_run(
        args.method,
        scenario,
        steps=args.steps,
        seed=args.seed,
        budget=args.budget,
        captioner=args.captioner,
        device=args.device,
        n_envs=args.n_envs,
        overrides=args.set,
        command=("lkbench", *sys.argv[1:]),
        eval_trials=args.trials,
        threads=args.threads,
        train_levels=args.train_levels,
    )
    from lkbench.runner import execute_run  # torch and SB3: only once the plan is valid

    out = Path(
        args.out or f"runs/{plan.scenario.name}__{plan.method.name}__{plan.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    # Under the folder's lock, as a sweep or `run --resume` works on it: a sweep that reaches this
    # folder meanwhile sees it taken instead of resuming a "running" run it thinks has died.
    with RunFolder(out).claimed("--out"):
        result = execute_run(plan, out, show_progress=not args.json)
    metrics = {k: v for k, v in result.items() if k != "ci95"}
    if args.json:
        print(json.dumps(result))
    else:
        _print_metrics(
            f"{plan.method.name} on {plan.scenario.name}: {plan.steps if plan.method.trains else 0} "
            f"training steps, seed {plan.seed}, {plan.eval_trials} evaluation trials",
            metrics,
        )
        print(f"wrote {out}")
    return 0


def _resume_run(args) -> int:
    from lkbench.plan import plan_from_folder
    from lkbench.run_folder import RunFolder
    from lkbench.runner import execute_run, resume_point

    out = Path(args.resume)
    run = RunFolder(out)
    plan = plan_from_folder(out)
    _, steps, trained = resume_point(plan, run)
    with run.claimed("--resume"):
        if not args.json and run.state() != "complete":
            doing = "evaluating (training had ended)" if trained else f"from step {steps} of {plan.steps}"
            print(f"resuming {out}: {doing}", file=sys.stderr)
        result = execute_run(plan, out, show_progress=not args.json, resume=True)
    if args.json:
        print(json.dumps(result))
    else:
        _print_metrics(
            f"{plan.method.name} on {plan.scenario.name} (resumed from step {steps})",
            {k: v for k, v in result.items() if k != "ci95"},
        )
        print(f"wrote {out}")
    return 0


def _check_cores(flag: str, count: int) -> None:
    """Refuse a process or thread count outside 1..this machine's cores."""
    cores = os.cpu_count() or 1
    if not 1 <= count <= cores:
        raise UsageError(f"{flag}: {count} (allowed: 1..{cores}, this machine's cores)")


POLICY_ONLY = ("algo", "vecnormalize", "observation", "name", "seed", "budget", "set", "out", "video")
"""Options of ``lkbench eval`` that only an outside policy (``--policy``) takes."""


def _cmd_eval(args) -> int:
    from lkbench.protocol import CHECKPOINT_TRIALS, evaluate_checkpoints, evaluate_run, evaluation_destination

    if args.precision not in (None, "fp32", "bf16"):
        raise UsageError(f"--precision: {args.precision!r} (allowed: fp32, bf16)")
    _check_cores("--workers", args.workers)
    if args.policy is not None:
        return _eval_policy(args)
    given = [f"--{name}" for name in POLICY_ONLY if getattr(args, name) is not None]
    if given:
        raise UsageError(f"{', '.join(given)}: only with --policy SPEC (a run folder records its own)")
    if args.run is None:
        raise UsageError("a run folder DIR, or --policy SPEC, is required")
    if args.checkpoints:
        refused = [
            flag
            for flag, given in (
                ("--scenario", args.scenario),
                ("--precision", args.precision),
                ("--levels", args.levels),
            )
            if given
        ]
        if refused:
            raise UsageError(
                f"--checkpoints: not with {', '.join(refused)} (checkpoints are driven on the run's scenario)"
            )
        results = evaluate_checkpoints(
            Path(args.run), CHECKPOINT_TRIALS if args.trials is None else args.trials, args.workers, args.replace
        )
        _print_checkpoints(results, args.json)
        return 0
    other = load_scenario(args.scenario) if args.scenario else None
    trials = 100 if args.trials is None else args.trials
    if args.levels not in (None, "test", "training"):
        raise UsageError(f"--levels: {args.levels!r} (allowed: test, training)")
    training = args.levels == "training"
    # Where it goes, said before it is written there.
    files = evaluation_destination(
        Path(args.run), trials, other.name if other else None, args.precision, args.replace, training
    )
    result = evaluate_run(
        Path(args.run),
        trials=trials,
        other=other,
        precision=args.precision,
        workers=args.workers,
        replace=args.replace,
        on_training_levels=training,
    )
    _print_evaluation(result, args.json)
    if not args.json:
        beside = files.folder.name == "reevaluations"
        print(f"wrote {files.json_path}" + (" (beside the run's own evaluation, which is unchanged)" if beside else ""))
    return 0


def _eval_policy(args) -> int:
    """``lkbench eval --policy SPEC``: an outside policy under the protocol, into a new run folder."""
    import time

    from lkbench.outside import evaluate_policy
    from lkbench.policies import load_outside_policy, parse_observation
    from lkbench.run_folder import RunFolder

    refused = [
        flag
        for flag, given in (("DIR", args.run), ("--checkpoints", args.checkpoints), ("--levels", args.levels))
        if given
    ]
    refused += ["--precision"] * (args.precision is not None)
    if refused:
        raise UsageError(f"--policy: not with {', '.join(refused)} (an outside policy is evaluated into --out)")
    if args.video:
        check_output_file(args.video, "--video", (".mp4",), args.replace)
    given = load_scenario(args.scenario) if args.scenario else None
    observation = None if args.observation is None else parse_observation(args.observation)
    policy = load_outside_policy(args.policy, args.algo, args.vecnormalize, observation)
    # Without --scenario an agent drives the scenario it trained on, anything else curved-traffic.
    default = policy.agent.training_scenario() if policy.agent is not None else load_scenario("curved-traffic")
    scenario = given or default
    name, seed = args.name or policy.default_name, policy.default_seed if args.seed is None else args.seed
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or f"runs/{scenario.name}__{name.replace(':', '-')}__seed{seed}__{stamp}")
    RunFolder(out).check_new(start_over=True, replace=args.replace)  # before its lock is made beside it
    # Under the folder's lock, as `run` works: a second command into the same folder is refused meanwhile.
    with RunFolder(out).claimed("--out"):
        result = evaluate_policy(
            policy,
            scenario,
            out,
            trials=args.trials,
            name=name,
            seed=seed,
            budget=args.budget,
            overrides=args.set,
            workers=args.workers,
            command=("lkbench", *sys.argv[1:]),
            replace=args.replace,
            video=Path(args.video) if args.video else None,
        )
    _print_evaluation(result, args.json, policy.origin)
    if not args.json:
        print(f"wrote {out}" + (f" and {args.video} (the camera of trial 0)" if args.video else ""))
    return 0


def _size(size_bytes: int) -> str:
    return f"{size_bytes / 1e6:.1f} MB"


def _cmd_agents(args) -> int:
    from lkbench.shipped_agents import AGENTS_DIR, shipped_agents

    agents = shipped_agents()
    if args.json:
        print(json.dumps({"folder": str(AGENTS_DIR), "agents": [card.summary() for card in agents.values()]}))
        return 0
    for card in agents.values():
        steps = f"{card.steps:,} steps"
        print(
            f"{card.name:<26} {card.method}, trained on {card.trained_on} ({card.budget} budget, {steps}, "
            f"seed {card.seed}), {_size(card.size_bytes)}"
        )
        for scenario, evaluation in card.evaluations.items():
            metrics, ci = evaluation["metrics"], evaluation["ci95"]
            low, high = ci.get("rmse_m", [float("nan")] * 2)
            print(
                f"  {scenario:<20} {evaluation['trials']:>3} trials  RMSE {metrics['rmse_m']:.3f} m [{low:.3f}, "
                f"{high:.3f}]  departures {metrics['departure_rate']:.2f}  failures "
                f"{metrics.get('failure_rate', float('nan')):.2f}  completion {metrics['completion']:.2f}"
            )
    total = sum(card.size_bytes for card in agents.values())
    print(f"{len(agents)} agents, {_size(total)} in {AGENTS_DIR}; lkbench eval --policy agent:NAME drives one")
    return 0


def _cmd_agents_export(args) -> int:
    from lkbench.shipped_agents import AGENTS_DIR, export_agent

    card = export_agent(Path(args.run), args.name, Path(args.out) if args.out else None, args.replace)
    if args.json:
        print(json.dumps(card.summary()))
    else:
        listed = card.path.parent.resolve() == AGENTS_DIR.resolve()
        use = f"lkbench agents lists it; --policy agent:{card.name}" if listed else f"--policy agent:{card.path}"
        print(f"wrote {card.path} and {card.weights_path.name} ({_size(card.size_bytes)}); {use} drives it")
    return 0


def _print_evaluation(result: dict, as_json: bool, origin: str | None = None) -> None:
    """``origin``: where the policy learned, for a person (default: the run's training scenario)."""
    if as_json:
        print(json.dumps(result))
        return
    origin = origin or f"trained on {result['trained_on']}"
    _print_metrics(
        f"{result['method']} ({origin}) on {result['scenario']}: {result['trials']} trials",
        {k: v for k, v in result.items() if k != "ci95"},
    )


CHECKPOINT_COLUMNS = ("steps_trained", "rmse_m", "departure_rate", "collision_rate", "completion", "steering_std")


def _print_checkpoints(results: list[dict], as_json: bool) -> None:
    """One row per evaluated stage of training (or one JSON object ``{"checkpoints": [...]}``)."""
    if as_json:
        print(json.dumps({"checkpoints": results}))
        return
    print(f"{results[0]['method']} seed {results[0]['seed']}: {results[0]['trials']} trials per stage of training")
    print("  ".join(f"{name:>14}" for name in CHECKPOINT_COLUMNS))
    for result in results:
        print(
            "  ".join(
                f"{result[name]:>14}" if name == "steps_trained" else f"{result[name]:>14.4g}"
                for name in CHECKPOINT_COLUMNS
            )
        )


def _cmd_show(args) -> int:
    from lkbench.compare import metrics_table

    try:
        print(metrics_table([Path(d) for d in args.runs]))
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _cmd_report(args) -> int:
    from lkbench.report import write_report

    if args.replace and not args.clips:
        raise UsageError("--replace: only with --clips (the page itself is always made again)")
    page = write_report(Path(args.dir), clips=args.clips, replace=args.replace, command=("lkbench", *sys.argv[1:]))
    print(f"wrote {page} (open it in a browser: {page.resolve().as_uri()})")
    return 0


def _cmd_compare(args) -> int:
    from lkbench.claims import claims_frame
    from lkbench.compare import compare

    report = compare([Path(d) for d in args.runs], Path(args.out), command=("lkbench", *sys.argv[1:]))
    if args.json:
        print(
            json.dumps(
                {
                    "out": str(report.out),
                    "groups": [
                        {
                            "trained_on": a.group.trained_on,
                            "scenario": a.group.scenario,
                            "method": a.group.method,
                            "seeds": a.group.seeds,
                            "mean": a.mean,
                            "ci95": a.ci95,
                            "iqm": a.iqm,
                        }
                        for a in report.aggregates
                    ],
                    "claims": {
                        trained_on: json.loads(claims_frame(checks).to_json(orient="records"))  # NaN -> null
                        for trained_on, checks in report.claims.items()
                    },
                    "left_out": [{"what": item.what, "reason": item.reason} for item in report.left_out],
                    "written": [str(p) for p in report.written],
                }
            )
        )
        return 0
    for agg in report.aggregates:
        g = agg.group
        where = g.scenario if g.scenario == g.trained_on else f"{g.trained_on} -> {g.scenario}"
        print(
            f"grouped {g.method} on {where}: seeds {g.seeds}, rmse_m {agg.mean['rmse_m']:.3f} "
            f"[{agg.ci95['rmse_m'][0]:.3f}, {agg.ci95['rmse_m'][1]:.3f}]"
        )
    for trained_on, checks in report.claims.items():
        for c in checks:
            if c.verdict != "not measured":
                print(
                    f"finding on {trained_on}: {c.claim.better} < {c.claim.worse} in {c.claim.metric} "
                    f"({c.claim.name}): {c.verdict}, difference {c.shown_difference}"
                    + (f"; IQM {c.iqm_verdict}, {c.shown_iqm_difference}" if c.iqm_verdict else "")
                )
    for item in report.left_out:
        print(f"left out {item.what}: {item.reason}")
    print(f"wrote {len(report.written)} files to {report.out} (start with {report.out / 'summary.md'})")
    return 0


def _level_count(text: str) -> int | None:
    """One of ``--train-levels``'s counts: a whole number, or ``all`` (every training level)."""
    return None if text == "all" else int(text)


def _split(text: str | None, cast=str, option: str = "") -> list | None:
    if text is None:
        return None
    try:
        return [cast(item.strip()) for item in text.split(",") if item.strip()]
    except ValueError:
        raise UsageError(f"{option}: {text!r} is not a comma-separated list of integers (e.g. 0,1,2)") from None


def _cmd_sweep(args) -> int:
    from lkbench.sweep import load_sweep, run_sweep, sweep_from_dict

    given = {
        "methods": _split(args.methods),
        "scenarios": _split(args.scenarios),
        "seeds": _split(args.seeds, int, "--seeds"),
        "eval_scenarios": _split(args.eval_scenarios),
        "budget": args.budget,
        "out": args.out,
        "steps": args.steps,
        "trials": args.trials,
        "eval_trials": args.eval_trials,
        "train_levels": _split(args.train_levels, _level_count, "--train-levels"),
        "eval_training_levels": True if args.eval_training_levels else None,
        "workers": args.workers,
        "threads": args.threads,
        "backend": args.backend,
        "address": args.address,
        "compare": False if args.no_compare else None,
        "set": args.set or None,
    }
    given = {key: value for key, value in given.items() if value is not None}
    spec = load_sweep(Path(args.file), given) if args.file else sweep_from_dict(given, "lkbench sweep")
    outcomes = run_sweep(spec)
    by_state = {state: [o for o in outcomes if o.state == state] for state in ("done", "skipped", "failed", "locked")}
    print(", ".join(f"{len(items)} {state}" for state, items in by_state.items()) + f" of {len(outcomes)} runs")
    for outcome in by_state["failed"]:
        print(f"failed {outcome.folder}: {outcome.detail} (traceback in its status.json)")
    for outcome in by_state["locked"]:
        print(f"locked {outcome.folder}: {outcome.detail}")
    if outcomes.comparison is not None:
        print(f"comparison: {outcomes.comparison}")
    elif outcomes.comparison_problem is not None:
        print(f"comparison not made: {outcomes.comparison_problem}")
    return 1 if by_state["failed"] else 0


def _check_highway_env(env_id: str) -> None:
    """Refuse an id that gymnasium cannot make, or whose environment is not highway-env's."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-env's ids)
    from highway_env.envs.common.abstract import AbstractEnv

    allowed = "allowed: a highway-env id, e.g. racetrack-v0 or highway-fast-v0, or module:id of your own"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium's notes on the id: the measurement shows them
            env = gym.make(env_id)
    except (gym.error.Error, ImportError) as exc:
        raise UsageError(f"--highway-env: {env_id!r} cannot be made: {exc} ({allowed})") from None
    kind = type(env.unwrapped).__name__
    env.close()
    if not isinstance(env.unwrapped, AbstractEnv):
        raise UsageError(f"--highway-env: {env_id} is {kind}, not a highway-env environment ({allowed})")


def _cmd_bench(args) -> int:
    from baselines.registry import get_method
    from lkbench import bench

    if args.repeats < 1:
        raise UsageError(f"--repeats: {args.repeats} (allowed: >= 1)")
    if not args.seconds > 0:
        raise UsageError(f"--seconds: {args.seconds:g} (allowed: > 0)")
    method = get_method(args.method)
    _check_cores("--threads", args.threads)
    if args.device not in ("cpu", "cuda"):
        raise UsageError(f"--device: {args.device!r} (allowed: cpu, cuda)")
    if args.what in ("train", "eval", "sweep", "determinism") and not method.trains:
        raise UsageError(f"--method: {method.name} does not train (allowed: a method that trains, e.g. blip-fuseppo)")
    from lkbench.device import resolve_device

    try:
        resolve_device(args.device)
    except ValueError as exc:
        raise UsageError(f"--device: {exc}") from None
    if args.model and args.what != "captioner":
        raise UsageError(f"--model: only `bench captioner` reads a captioner's weights (got `bench {args.what}`)")
    if args.run and args.what != "eval":
        raise UsageError(f"--run: only `bench eval` times a run's model (got `bench {args.what}`)")
    if args.highway_env is not None:
        if args.what != "env":
            raise UsageError(
                f"--highway-env: only `bench env` times a highway-env environment (got `bench {args.what}`)"
            )
        _check_highway_env(args.highway_env)
    result = bench.run(
        args.what,
        scenario=load_scenario(args.scenario),
        seconds=args.seconds,
        method=args.method,
        repeats=args.repeats,
        threads=args.threads,
        device=args.device,
        run_folder=Path(args.run) if args.run else None,
        highway_env=args.highway_env,
        model=Path(args.model) if args.model else None,
    )
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in _flat(result).items():
            if isinstance(value, list):
                value = ", ".join(f"{v:.4g}" for v in value)
            print(f"{key:<28} {value:.4g}" if isinstance(value, float) else f"{key:<28} {value}")
    return 0


def _cmd_captioner_train(args) -> int:
    from dataclasses import fields

    import torch

    from lkbench.captioner_training import CaptionerTraining, train_captioner
    from lkbench.semantic.learned import CARD_FILE, WEIGHTS_FILE

    _check_cores("--threads", args.threads)
    given = {f.name: getattr(args, f.name) for f in fields(CaptionerTraining) if getattr(args, f.name) is not None}
    for name in ("frames", "epochs", "batch_size"):
        if name in given and given[name] < 1:
            raise UsageError(f"--{name.replace('_', '-')}: {given[name]} (allowed: >= 1)")
    if "learning_rate" in given and not given["learning_rate"] > 0:
        raise UsageError(f"--learning-rate: {given['learning_rate']:g} (allowed: > 0)")
    out = check_output_folder(args.out, "--out", (WEIGHTS_FILE, CARD_FILE), args.replace)
    frames_file = Path(args.frames_file) if args.frames_file else None
    if frames_file is not None and not frames_file.is_file():
        check_output_file(frames_file, "--frames-file", (".npz",))  # rendered, then written there
    elif frames_file is not None and frames_file.suffix != ".npz":
        raise UsageError(f"--frames-file: {frames_file} (allowed: a path ending in .npz)")
    torch.set_num_threads(args.threads)
    command = ("lkbench", *sys.argv[1:])
    try:
        card = train_captioner(
            CaptionerTraining(**given), out, command, lambda line: print(line, file=sys.stderr), frames_file
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    accuracy = card["validation"]
    for slot, value in accuracy["slot_accuracy"].items():
        print(f"{slot:<12} {value:.3f}")
    print(f"{'exact match':<12} {accuracy['exact_match']:.3f}  ({accuracy['frames']} validation frames)")
    print(f"wrote {out / 'weights.pt'} and {out / 'card.json'}")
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
    preview.add_argument("--replace", action="store_true", help="overwrite OUT.png if it exists")
    preview.add_argument("--level", type=int, help="a scenario family's level to draw (default: test level 0)")
    levels = scenario_cmds.add_parser("levels", help="print a scenario family's levels as plain scenarios (YAML)")
    levels.add_argument("file", metavar="FAMILY")
    levels.add_argument("levels", metavar="LEVELS", help="comma-separated level seeds, e.g. 0,1,100000")
    levels.set_defaults(func=_cmd_levels)
    preview.set_defaults(func=_cmd_preview)
    profile = scenario_cmds.add_parser(
        "reward-profile", help="plot the reward and its terms against lateral offset, per lane"
    )
    profile.add_argument("file", metavar="FILE")
    profile.add_argument("-o", "--output", required=True, metavar="OUT.png")
    profile.add_argument("--json", action="store_true", help="print one JSON object: each lane's best offset")
    profile.add_argument("--replace", action="store_true", help="overwrite OUT.png if it exists")
    profile.set_defaults(func=_cmd_reward_profile)

    listing = commands.add_parser("scenarios", help="list the shipped scenarios")
    listing.set_defaults(func=_cmd_scenarios)

    drive = commands.add_parser("drive", help="drive with a non-learning controller and report the metrics")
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

    methods = commands.add_parser("methods", help="list the methods `run` accepts")
    methods.add_argument(
        "--verbose", action="store_true", help="their observations, default settings and departures from the paper"
    )
    methods.set_defaults(func=_cmd_methods)

    run = commands.add_parser("run", help="train a method, save it, evaluate it: writes a run folder")
    run.add_argument("--method", metavar="M", help="see `lkbench methods` (required unless --resume)")
    run.add_argument("--resume", metavar="DIR", help="continue the unfinished run in DIR from its last checkpoint")
    run.add_argument("--scenario", default="curved-traffic", metavar="FILE")
    run.add_argument(
        "--budget",
        default="smoke",
        metavar="smoke|quick|standard|paper",
        help="preset of steps, camera size and evaluation trials (default smoke; see docs/running.md)",
    )
    run.add_argument("--steps", type=int, help="training steps (default: the budget's)")
    run.add_argument("--seed", type=int, help="training seed (default: drawn and printed)")
    run.add_argument("--out", metavar="DIR", help="run folder (default runs/SCENARIO__METHOD__SEED__TIME)")
    run.add_argument("--captioner", metavar="template|blip|learned", help="override the scenario's semantic.captioner")
    run.add_argument("--device", default="auto", metavar="auto|cpu|cuda")
    run.add_argument("--trials", type=int, help="evaluation trials after training (default: the budget's)")
    run.add_argument("--n-envs", type=int, default=1, dest="n_envs", help="parallel environments")
    run.add_argument(
        "--train-levels",
        type=int,
        dest="train_levels",
        help="on a scenario family: train on its first N training levels (default: every one, a new one each episode)",
    )
    run.add_argument(
        "--threads",
        type=int,
        default=1,
        help="cores the run may use (torch threads for training, processes for evaluation); default 1, "
        "as in a sweep; give a run that owns the machine all of them",
    )
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a method setting (learning_rate=1e-4) or a scenario field (scenario.traffic.vehicles=4)",
    )
    run.add_argument("--json", action="store_true", help="print one JSON object (eval.json) and no progress bar")
    run.set_defaults(func=_cmd_run)

    evaluate = commands.add_parser(
        "eval", help="re-evaluate a finished run (on its scenario or another), or evaluate an outside policy"
    )
    evaluate.add_argument("run", nargs="?", metavar="DIR", help="a run folder (or give --policy)")
    evaluate.add_argument("--trials", type=int, help="trials (default 100, or --budget's; 20 with --checkpoints)")
    evaluate.add_argument(
        "--checkpoints",
        action="store_true",
        help="evaluate every checkpoint and the final model (results in DIR/checkpoints/eval-N.json)",
    )
    evaluate.add_argument(
        "--scenario",
        metavar="OTHER",
        help="drive the trained model on another scenario; results go beside the run's own as eval-NAME.json "
        "(with --policy: the scenario it is evaluated on, default curved-traffic)",
    )
    evaluate.add_argument(
        "--precision", metavar="fp32|bf16", help="evaluate in another precision than the run trained in"
    )
    evaluate.add_argument("--workers", type=int, default=1, help="processes that step the trials' environments")
    evaluate.add_argument(
        "--levels",
        metavar="test|training",
        help="a run trained on a scenario family: drive its test levels (default) or the levels it trained on "
        "(written as eval-NAME-training-levels.json: the generalisation gap)",
    )
    evaluate.add_argument(
        "--replace",
        action="store_true",
        help="replace the run's evaluation on this scenario (or its checkpoints', or --out's folder) instead of "
        "writing beside it (DIR/reevaluations/)",
    )
    evaluate.add_argument("--json", action="store_true")
    outside = evaluate.add_argument_group("an outside policy (writes a run folder, as lkbench run does)")
    outside.add_argument(
        "--policy", metavar="SPEC", help="a stable-baselines3 model file (model.zip) or package.module:factory"
    )
    outside.add_argument(
        "--algo",
        metavar="NAME",
        help="the model file's algorithm: ppo, a2c, sac, td3, ddpg, dqn or module:Class (default: what the file says)",
    )
    outside.add_argument("--vecnormalize", metavar="FILE", help="the model's saved VecNormalize statistics")
    outside.add_argument(
        "--observation",
        metavar="KEYS",
        help="a factory policy's observation: image,lidar,pid,semantic or none (default: its observation_space's, "
        "else image,lidar,pid)",
    )
    outside.add_argument("--name", help="the method name it is compared under (default policy:FILE-STEM)")
    outside.add_argument("--seed", type=int, help="the seed it was trained with, for grouping (default 0)")
    outside.add_argument(
        "--budget",
        metavar="smoke|quick|standard|paper",
        help="observe the camera of this budget's runs "
        "and be compared with them (default: the scenario's own camera, budget none)",
    )
    outside.add_argument(
        "--set", action="append", metavar="scenario.SECTION.FIELD=VALUE", help="change a scenario field, as for run"
    )
    outside.add_argument("--out", metavar="DIR", help="run folder (default runs/SCENARIO__NAME__seedS__TIME)")
    outside.add_argument("--video", metavar="OUT.mp4", help="also write an MP4 of the camera during trial 0")
    evaluate.set_defaults(func=_cmd_eval)

    agents = commands.add_parser("agents", help="the shipped trained agents and their committed scores")
    agents.add_argument("--json", action="store_true", help="print one JSON object: every agent's card summary")
    agents.set_defaults(func=_cmd_agents)
    agents_cmds = agents.add_subparsers(dest="agents_command", metavar="export")
    export = agents_cmds.add_parser("export", help="make an agent (weights + card) from a finished run folder")
    export.add_argument("run", metavar="RUN_DIR")
    export.add_argument("--name", required=True, help="the agent's name, e.g. ppo-seed4")
    export.add_argument("--out", metavar="DIR", help="where to write it (default: the catalogue of this checkout)")
    export.add_argument("--replace", action="store_true", help="replace an agent of that name there")
    export.add_argument("--json", action="store_true", help="print one JSON object: the new agent's summary")
    export.set_defaults(func=_cmd_agents_export)

    show = commands.add_parser("show", help="the metrics of finished run folders side by side (95%% intervals)")
    show.add_argument("runs", nargs="+", metavar="DIR")
    show.set_defaults(func=_cmd_show)

    comparison = commands.add_parser("compare", help="tables, figures and summary.md across run folders")
    comparison.add_argument("runs", nargs="+", metavar="DIR", help="run folders, or folders that hold them")
    comparison.add_argument("--out", required=True, metavar="DIR")
    comparison.add_argument("--json", action="store_true", help="print one JSON object of the groups and files")
    comparison.set_defaults(func=_cmd_compare)

    report = commands.add_parser("report", help="a comparison folder's page (index.html): tables, findings, clips")
    report.add_argument("dir", metavar="DIR", help="a folder lkbench compare wrote")
    report.add_argument(
        "--clips", action="store_true", help="first drive each method's trial 0 beside pid's (DIR/clips/, minutes)"
    )
    report.add_argument("--replace", action="store_true", help="with --clips: make the clips again")
    report.set_defaults(func=_cmd_report)

    sweep = commands.add_parser("sweep", help="methods x scenarios x seeds, resumable, local processes or Ray")
    sweep.add_argument("file", nargs="?", metavar="FILE.yaml", help="a sweep file (options below override it)")
    sweep.add_argument("--methods", metavar="LIST", help="comma-separated, see `lkbench methods`")
    sweep.add_argument("--scenarios", metavar="LIST", help="comma-separated scenario names or files")
    sweep.add_argument("--seeds", metavar="LIST", help="comma-separated training seeds, e.g. 0,1,2")
    sweep.add_argument("--budget", metavar="smoke|quick|standard|paper")
    sweep.add_argument("--out", metavar="DIR", help="folder of the run folders")
    sweep.add_argument("--steps", type=int, help="training steps (default: the budget's)")
    sweep.add_argument("--trials", type=int, help="evaluation trials (default: the budget's)")
    sweep.add_argument(
        "--eval-scenarios",
        dest="eval_scenarios",
        metavar="LIST",
        help="also drive every run on these scenarios (generalisation)",
    )
    sweep.add_argument("--eval-trials", dest="eval_trials", type=int, help="trials on --eval-scenarios")
    sweep.add_argument(
        "--train-levels",
        dest="train_levels",
        metavar="LIST",
        help="on scenario families: a run per count of training levels, e.g. 1,10,100,all (default all)",
    )
    sweep.add_argument(
        "--eval-training-levels",
        dest="eval_training_levels",
        action="store_true",
        help="on scenario families: also drive every run on its training levels (the generalisation gap)",
    )
    sweep.add_argument("--workers", type=int, help="runs at a time (default 1)")
    sweep.add_argument("--threads", type=int, help="cores each run may use (default 1; workers x threads <= cores)")
    sweep.add_argument("--backend", metavar="local|ray", help="worker processes here (default) or Ray tasks")
    sweep.add_argument("--address", metavar="ADDRESS", help="Ray cluster to join (default: start a local one)")
    sweep.add_argument("--no-compare", dest="no_compare", action="store_true", help="skip `compare` at the end")
    sweep.add_argument("--set", action="append", metavar="KEY=VALUE", help="as for `run`, given to every run")
    sweep.set_defaults(func=_cmd_sweep)

    bench = commands.add_parser("bench", help="measure speeds, side by side in one run")
    bench.add_argument(
        "what", choices=["env", "lane-detector", "train", "eval", "semantic", "captioner", "sweep", "determinism"]
    )
    bench.add_argument(
        "--method",
        default="blip-fuseppo",
        help="the method `bench train`, `bench eval`, `bench sweep` and `bench determinism` use",
    )
    bench.add_argument("--scenario", default="curved-traffic", metavar="FILE")
    bench.add_argument("--seconds", type=float, default=5.0, help="time spent on each measured side")
    bench.add_argument(
        "--repeats", type=int, default=3, help="`bench sweep`: pairs of sweeps (1, 2 workers) per backend"
    )
    bench.add_argument(
        "--threads", type=int, default=1, help="`train`: torch threads and evaluation processes; `eval`: processes"
    )
    bench.add_argument("--device", default="cpu", metavar="cpu|cuda", help="`bench train`: where the networks run")
    bench.add_argument("--run", metavar="DIR", help="`bench eval`: time this finished run's model (default: untrained)")
    bench.add_argument(
        "--highway-env",
        dest="highway_env",
        metavar="ID",
        help="`bench env`: time this highway-env environment bare and under lkbench's sensor wrappers "
        "(e.g. racetrack-v0; the sensors' settings from --scenario)",
    )
    bench.add_argument(
        "--model", metavar="DIR", help="`bench captioner`: weights from `lkbench captioner train` (default: shipped)"
    )
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=_cmd_bench)

    captioner = commands.add_parser("captioner", help="train the learned captioner (image -> template caption)")
    captioner_cmds = captioner.add_subparsers(dest="captioner_command", required=True, metavar="SUBCOMMAND")
    train = captioner_cmds.add_parser(
        "train", help="render labelled frames, train, write weights.pt and card.json into --out"
    )
    train.add_argument("--out", metavar="DIR", required=True, help="folder for the weights and their card")
    train.add_argument("--frames", type=int, help="rendered training frames, each also mirrored (default 16000)")
    train.add_argument("--epochs", type=int, help="passes over the training frames (default 30)")
    train.add_argument("--batch-size", type=int, help="frames per gradient step (default 128)")
    train.add_argument("--learning-rate", type=float, help="Adam's initial step size, cosine to 0 (default 0.002)")
    train.add_argument("--seed", type=int, help="network, batch order and training episodes (default 0)")
    train.add_argument("--view", choices=["bev", "front"], help="camera view of the frames (default bev)")
    train.add_argument(
        "--frames-file", metavar="FILE.npz", help="read the rendered frames from FILE, or render and write them there"
    )
    train.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    train.add_argument("--replace", action="store_true", help="overwrite the weights and card already in --out")
    train.set_defaults(func=_cmd_captioner_train)
    return parser


class _StderrHandler(logging.Handler):
    """Log lines as plain messages on the stderr of the moment (tests swap it)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def _show_library_log() -> None:
    """lkbench's progress and notes (INFO and up) on stderr; other packages' logs untouched."""
    logger = logging.getLogger("lkbench")
    if not any(isinstance(handler, _StderrHandler) for handler in logger.handlers):
        logger.addHandler(_StderrHandler())
        logger.setLevel(logging.INFO)
        logger.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lkbench`` console script."""
    args = build_parser().parse_args(argv)
    _show_library_log()
    try:
        # A polite kill (SIGTERM) ends a command as Ctrl-C does: runs marked interrupted, workers stopped.
        with sigterm_interrupts():
            return args.func(args)
    except InputProblems as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"lkbench {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`lkbench ... | head`): the work is done and saved, only
        # the printing is cut short. Point stdout at nothing so the interpreter's final flush is quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        # lkbench's own failure, not the user's input: one line, and the traceback on request.
        if os.environ.get("LKBENCH_TRACEBACK"):
            raise
        print(
            f"lkbench {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(LKBENCH_TRACEBACK=1 shows the traceback; please report it)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
