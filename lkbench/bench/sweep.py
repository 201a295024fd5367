"""``lkbench bench sweep``: a sweep's throughput with 1 and 2 workers, on the local and the Ray backend."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lkbench.bench.harness import in_turn
from lkbench.scenario import Scenario
from lkbench.sweep import SweepError, open_backend, run_sweep, sweep_from_dict

__all__ = ["bench_sweep", "BENCH_SWEEP_TRIALS", "BENCH_SWEEP_REPEATS"]

BENCH_SWEEP_TRIALS = 6
"""Evaluation trials per bench-sweep run: with them a smoke run lasts about 5 s, so per-task overheads stay small."""
BENCH_SWEEP_REPEATS = 3
"""Pairs of sweeps (1 and 2 workers) per backend: one pair alone moved by +-0.15 on this machine."""


def bench_sweep(
    scenario: Scenario, method: str = "blip-fuseppo", runs: int = 8, repeats: int = BENCH_SWEEP_REPEATS
) -> dict:
    """Throughput of the same ``runs`` smoke runs with 1 and 2 workers, on the local and the Ray backend.

    Each backend is opened once with 2 workers (a local pool; a local Ray instance) and warmed up
    by an untimed sweep of two runs, so that every worker has imported lkbench and built its first
    environment, as in a long sweep; "1 worker" is one run in flight on it. Then ``repeats`` pairs
    of sweeps, 1 and 2 workers, the order flipped every other pair so that a machine that drifts
    does not favour one side. The speed-up is the median of the pairs' ratios of ``tasks_wall_s``
    (first run submitted to last result), every ratio beside it; ``*_warm_up_s`` is the opening
    and the warm-up, which a user waits for once per sweep.
    """
    result: dict = {
        "method": method,
        "scenario": scenario.name,
        "runs": runs,
        "budget": "smoke",
        "trials": BENCH_SWEEP_TRIALS,
        "repeats": repeats,
    }
    with tempfile.TemporaryDirectory() as folder:

        def tasks_wall_s(pool, backend: str, workers: int, name: str, seeds: list[int]) -> float:
            spec = sweep_from_dict(
                {
                    "methods": [method],
                    "scenarios": [scenario.source],
                    "seeds": seeds,
                    "budget": "smoke",
                    "trials": BENCH_SWEEP_TRIALS,
                    "workers": workers,
                    "backend": backend,
                    "compare": False,
                    "out": str(Path(folder) / name),
                },
                "bench",
            )
            failed = [o for o in run_sweep(spec, show=False, backend=pool) if o.state != "done"]
            if failed:
                raise RuntimeError(f"bench sweep: {failed[0].folder} {failed[0].state}: {failed[0].detail}")
            return json.loads((Path(spec.out) / "sweep.json").read_text())["tasks_wall_s"]

        for backend in ("local", "ray"):
            started = time.perf_counter()
            try:
                pool = open_backend(backend, 2)
            except SweepError as exc:
                result[f"{backend}_speedup_2_workers"] = None
                result[f"{backend}_note"] = str(exc)
                continue
            try:
                tasks_wall_s(pool, backend, 2, f"{backend}-warm-up", [runs, runs + 1])
                result[f"{backend}_warm_up_s"] = time.perf_counter() - started
                walls: dict[int, list[float]] = {1: [], 2: []}
                for pair in range(repeats):
                    for workers in in_turn((1, 2), pair):
                        walls[workers].append(
                            tasks_wall_s(pool, backend, workers, f"{backend}-{workers}-{pair}", list(range(runs)))
                        )
            finally:
                pool.close()
            ratios = [one / two for one, two in zip(walls[1], walls[2])]
            result[f"{backend}_1_worker_tasks_wall_s"] = walls[1]
            result[f"{backend}_2_workers_tasks_wall_s"] = walls[2]
            result[f"{backend}_speedups"] = ratios
            result[f"{backend}_speedup_2_workers"] = float(np.median(ratios))
    return result
