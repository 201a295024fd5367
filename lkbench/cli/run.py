"""``lkbench run`` (and ``run --resume``) and ``lkbench eval`` (a run folder, its checkpoints, an outside policy).

The training code (torch, stable-baselines3) is imported once the input has been checked, so that a
bad option is refused at once.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lkbench.atomic import json_text
from lkbench.cli.common import UsageError, check_cores, command_line, print_metrics
from lkbench.output_paths import check_output_file
from lkbench.outside import evaluate_policy
from lkbench.plan import plan_from_folder, plan_run
from lkbench.policies import load_outside_policy, parse_observation
from lkbench.protocol import CHECKPOINT_TRIALS, evaluate_checkpoints, evaluate_run, evaluation_destination
from lkbench.run_folder import RunFolder
from lkbench.scenario import load_scenario

__all__ = ["OPTIONS", "POLICY_ONLY"]


def _cmd_run(args) -> int:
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
        command=command_line(),
        eval_trials=args.trials,
        threads=args.threads,
        train_levels=args.train_levels,
    )
    out = Path(
        args.out or f"runs/{plan.scenario.name}__{plan.method.name}__{plan.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    result, _ = _execute(plan, out, "--out", args.json, resume=False)
    metrics = {k: v for k, v in result.items() if k != "ci95"}
    if args.json:
        print(json_text(result))
    else:
        print_metrics(
            f"{plan.method.name} on {plan.scenario.name}: {plan.steps if plan.method.trains else 0} "
            f"training steps, seed {plan.seed}, {plan.eval_trials} evaluation trials",
            metrics,
        )
        print(f"wrote {out}")
    return 0


def _execute(plan, out: Path, option: str, quiet: bool, resume: bool) -> tuple[dict, int]:
    """Train and evaluate ``plan`` into ``out`` (a resume: from where it stopped, which it says first unless
    ``quiet``); the result and the step training went on from.

    Under the folder's lock (``option`` names the folder in the refusal when another process holds it), as a
    sweep works on it: a sweep that reaches this folder meanwhile sees it taken instead of resuming a
    "running" run it thinks has died.
    """
    from lkbench.runner import execute_run, resume_point  # torch and SB3: only once the plan is valid

    run = RunFolder(out)
    steps = 0
    with run.claimed(option):
        if resume:
            _, steps, trained = resume_point(plan, run)
            if not quiet and run.state() != "complete":
                doing = "evaluating (training had ended)" if trained else f"from step {steps} of {plan.steps}"
                print(f"resuming {out}: {doing}", file=sys.stderr)
        result = execute_run(plan, out, show_progress=not quiet, resume=resume)
    return result, steps


def _resume_run(args) -> int:
    out = Path(args.resume)
    plan = plan_from_folder(out)
    result, steps = _execute(plan, out, "--resume", args.json, resume=True)
    if args.json:
        print(json_text(result))
    else:
        print_metrics(
            f"{plan.method.name} on {plan.scenario.name} (resumed from step {steps})",
            {k: v for k, v in result.items() if k != "ci95"},
        )
        print(f"wrote {out}")
    return 0


POLICY_ONLY = ("algo", "vecnormalize", "observation", "name", "seed", "budget", "set", "out", "video", "video_trial")
"""Options of ``lkbench eval`` that only an outside policy (``--policy``) takes."""


def _cmd_eval(args) -> int:
    if args.precision not in (None, "fp32", "bf16"):
        raise UsageError(f"--precision: {args.precision!r} (allowed: fp32, bf16)")
    check_cores("--workers", args.workers)
    if args.policy is not None:
        return _eval_policy(args)
    given = [f"--{name.replace('_', '-')}" for name in POLICY_ONLY if getattr(args, name) is not None]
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
    refused = [
        flag
        for flag, given in (("DIR", args.run), ("--checkpoints", args.checkpoints), ("--levels", args.levels))
        if given
    ]
    refused += ["--precision"] * (args.precision is not None)
    if refused:
        raise UsageError(f"--policy: not with {', '.join(refused)} (an outside policy is evaluated into --out)")
    if args.video_trial is not None and not args.video:
        raise UsageError("--video-trial: only with --video OUT.mp4 (it says which trial the video shows)")
    if args.video:
        check_output_file(args.video, "--video", (".mp4",), args.replace)
    video_trial = args.video_trial or 0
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
            command=command_line(),
            replace=args.replace,
            video=Path(args.video) if args.video else None,
            video_trial=video_trial,
        )
    _print_evaluation(result, args.json, policy.origin)
    if not args.json:
        print(f"wrote {out}" + (f" and {args.video} (the camera of trial {video_trial})" if args.video else ""))
    return 0


def _print_evaluation(result: dict, as_json: bool, origin: str | None = None) -> None:
    """``origin``: where the policy learned, for a person (default: the run's training scenario)."""
    if as_json:
        print(json_text(result))
        return
    origin = origin or f"trained on {result['trained_on']}"
    print_metrics(
        f"{result['method']} ({origin}) on {result['scenario']}: {result['trials']} trials",
        {k: v for k, v in result.items() if k != "ci95"},
    )


CHECKPOINT_COLUMNS = ("steps_trained", "rmse_m", "departure_rate", "collision_rate", "completion", "steering_std")


def _print_checkpoints(results: list[dict], as_json: bool) -> None:
    """One row per evaluated stage of training (or one JSON object ``{"checkpoints": [...]}``)."""
    if as_json:
        print(json_text({"checkpoints": results}))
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


def _run_options(run: argparse.ArgumentParser) -> None:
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


def _eval_options(evaluate: argparse.ArgumentParser) -> None:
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
    outside.add_argument("--video", metavar="OUT.mp4", help="also write an MP4 of the camera during one trial")
    outside.add_argument(
        "--video-trial",
        type=int,
        metavar="N",
        help="with --video: the trial it shows, as numbered in the logs (default 0; on a family, test level N)",
    )
    evaluate.set_defaults(func=_cmd_eval)


OPTIONS = {"run": _run_options, "eval": _eval_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
