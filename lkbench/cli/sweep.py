"""``lkbench sweep``: a sweep file and the options that override it, run (and compared) by :mod:`lkbench.sweep`."""

from __future__ import annotations

import argparse
from pathlib import Path

from lkbench.cli.common import split
from lkbench.sweep import load_sweep, run_sweep, sweep_from_dict

__all__ = ["OPTIONS"]


def _level_count(text: str) -> int | None:
    """One of ``--train-levels``'s counts: a whole number, or ``all`` (every training level)."""
    return None if text == "all" else int(text)


def _cmd_sweep(args) -> int:
    given = {
        "methods": split(args.methods),
        "scenarios": split(args.scenarios),
        "seeds": split(args.seeds, int, "--seeds"),
        "eval_scenarios": split(args.eval_scenarios),
        "budget": args.budget,
        "out": args.out,
        "steps": args.steps,
        "trials": args.trials,
        "eval_trials": args.eval_trials,
        "train_levels": split(args.train_levels, _level_count, "--train-levels"),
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


def _sweep_options(sweep: argparse.ArgumentParser) -> None:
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


OPTIONS = {"sweep": _sweep_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
