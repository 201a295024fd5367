"""``lkbench bench``: speeds and accuracies measured side by side in one run.

These machines are noisy, so the sides being compared are timed in alternating blocks within one
process and reported as ratios beside the absolute figures (:mod:`lkbench.bench.harness`, which every
measurement uses). One module per measurement: :mod:`~lkbench.bench.env` (``env``, with ``--highway-env``
too), :mod:`~lkbench.bench.lane_detector`, :mod:`~lkbench.bench.semantic` (``semantic``, ``captioner``),
:mod:`~lkbench.bench.train` (``train``, ``caps``), :mod:`~lkbench.bench.evaluation` (``eval``),
:mod:`~lkbench.bench.determinism` and :mod:`~lkbench.bench.sweep`.
"""

from __future__ import annotations

from pathlib import Path

from lkbench.bench.determinism import DETERMINISM_BATCH, KERNEL_CAPS, bench_determinism
from lkbench.bench.env import bench_env, bench_highway_env
from lkbench.bench.evaluation import bench_eval
from lkbench.bench.harness import BLOCK_STEPS
from lkbench.bench.lane_detector import bench_lane_detector
from lkbench.bench.semantic import CAPTIONER_FRAMES, bench_captioner, bench_semantic
from lkbench.bench.sweep import BENCH_SWEEP_REPEATS, BENCH_SWEEP_TRIALS, bench_sweep
from lkbench.bench.train import BENCH_CAPS, bench_caps, bench_train
from lkbench.protocol import EVAL_BATCH, TORCH_THREADS
from lkbench.scenario import Scenario, SensorSettings

__all__ = [
    "run",
    "bench_env",
    "bench_highway_env",
    "bench_lane_detector",
    "bench_semantic",
    "bench_train",
    "bench_caps",
    "BENCH_CAPS",
    "bench_eval",
    "bench_sweep",
    "bench_captioner",
    "bench_determinism",
    "BLOCK_STEPS",
    "KERNEL_CAPS",
    "DETERMINISM_BATCH",
    "CAPTIONER_FRAMES",
    "BENCH_SWEEP_TRIALS",
    "BENCH_SWEEP_REPEATS",
]


def run(
    what: str,
    scenario: Scenario,
    seconds: float = 5.0,
    method: str = "blip-fuseppo",
    repeats: int = BENCH_SWEEP_REPEATS,
    threads: int = TORCH_THREADS,
    device: str = "cpu",
    run_folder: Path | None = None,
    highway_env: str | None = None,
    model: Path | None = None,
) -> dict:
    """Dispatch ``lkbench bench WHAT``; ``env`` with ``highway_env`` times that highway-env id under the wrappers;
    ``captioner`` measures the learned captioner's weights in ``model`` (None: the shipped ones)."""
    if what == "env" and highway_env is not None:
        return bench_highway_env(highway_env, SensorSettings.from_scenario(scenario), seconds)
    if what == "env":
        return bench_env(scenario, seconds)
    if what == "train":
        return bench_train(scenario, method, threads=threads, device=device)
    if what == "caps":
        return bench_caps(scenario, method, threads=threads, device=device)
    if what == "eval":
        return bench_eval(scenario, method, trials=2 * EVAL_BATCH, workers=threads, run=run_folder)
    if what == "lane-detector":
        return bench_lane_detector()
    if what == "semantic":
        return bench_semantic(scenario, seconds)
    if what == "sweep":
        return bench_sweep(scenario, method, repeats=repeats)
    if what == "captioner":
        return bench_captioner(model)
    if what == "determinism":
        return bench_determinism(scenario, method)
    raise ValueError(
        f"bench: unknown measurement {what!r} "
        "(allowed: env, lane-detector, train, caps, eval, semantic, captioner, sweep, determinism)"
    )
