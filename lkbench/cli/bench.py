"""``lkbench bench``: speeds measured side by side in one run (:mod:`lkbench.bench`).

The measurements (torch, highway-env) are imported once the options have been checked.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from baselines.registry import get_method
from lkbench.atomic import json_text
from lkbench.cli.common import UsageError, check_cores
from lkbench.device import resolve_device
from lkbench.scenario import load_scenario

__all__ = ["OPTIONS"]


def _flat(result: dict, prefix: str = "") -> dict:
    """Nested results as one level, keys joined by dots (``bev.curved-clear.static_error_m``)."""
    flat: dict = {}
    for key, value in result.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _cmd_bench(args) -> int:
    if args.repeats < 1:
        raise UsageError(f"--repeats: {args.repeats} (allowed: >= 1)")
    if not args.seconds > 0:
        raise UsageError(f"--seconds: {args.seconds:g} (allowed: > 0)")
    method = get_method(args.method)
    check_cores("--threads", args.threads)
    if args.device not in ("cpu", "cuda"):
        raise UsageError(f"--device: {args.device!r} (allowed: cpu, cuda)")
    if args.what in ("train", "caps", "eval", "sweep", "determinism") and not method.trains:
        raise UsageError(f"--method: {method.name} does not train (allowed: a method that trains, e.g. blip-fuseppo)")
    try:
        resolve_device(args.device)
    except ValueError as exc:
        raise UsageError(f"--device: {exc}") from None
    if args.model and args.what != "captioner":
        raise UsageError(f"--model: only `bench captioner` reads a captioner's weights (got `bench {args.what}`)")
    if args.run and args.what != "eval":
        raise UsageError(f"--run: only `bench eval` times a run's model (got `bench {args.what}`)")
    if args.highway_env is not None and args.what != "env":
        raise UsageError(f"--highway-env: only `bench env` times a highway-env environment (got `bench {args.what}`)")
    from lkbench import bench, wrappers  # torch, highway-env: once the options are checked

    if args.highway_env is not None:
        wrappers.check_highway_env(args.highway_env, "--highway-env")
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
        print(json_text(result))
    else:
        for key, value in _flat(result).items():
            if isinstance(value, list):
                value = ", ".join(f"{v:.4g}" for v in value)
            print(f"{key:<28} {value:.4g}" if isinstance(value, float) else f"{key:<28} {value}")
    return 0


def _bench_options(bench: argparse.ArgumentParser) -> None:
    bench.add_argument(
        "what",
        choices=["env", "lane-detector", "train", "caps", "eval", "semantic", "captioner", "sweep", "determinism"],
    )
    bench.add_argument(
        "--method",
        default="blip-fuseppo",
        help="the method `bench train`, `bench caps`, `bench eval`, `bench sweep` and `bench determinism` use",
    )
    bench.add_argument("--scenario", default="curved-traffic", metavar="FILE")
    bench.add_argument("--seconds", type=float, default=5.0, help="time spent on each measured side")
    bench.add_argument(
        "--repeats", type=int, default=3, help="`bench sweep`: pairs of sweeps (1, 2 workers) per backend"
    )
    bench.add_argument(
        "--threads",
        type=int,
        default=1,
        help="`train`: torch threads and evaluation processes; `caps`: torch threads; `eval`: processes",
    )
    bench.add_argument(
        "--device", default="cpu", metavar="cpu|cuda", help="`bench train`, `bench caps`: where the networks run"
    )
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


OPTIONS = {"bench": _bench_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
