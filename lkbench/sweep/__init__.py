"""``lkbench sweep``: every (scenario, method, seed) run of a benchmark, on local processes or Ray.

One run folder per task, ``OUT/SCENARIO__METHOD__seedS``; an outside policy of ``policies`` is
evaluated on every scenario (as ``lkbench eval --policy`` with the sweep's budget), into
``OUT/SCENARIO__NAME__seedS``. A rerun skips finished runs, resumes
interrupted ones from their last checkpoint and starts failed ones again. Each task holds an
exclusive lock on its folder while it works (``OUT/.locks``), and a sweep holds one on ``OUT``, so
two sweeps on one folder refuse rather than interleave. The scheduling is an existing engine's: a
``concurrent.futures`` process pool, or Ray tasks of one CPU each.

The package: :mod:`~lkbench.sweep.spec` (the sweep file's schema and validation),
:mod:`~lkbench.sweep.tasks` (planning the tasks, checking them, running one under its folder's lock),
:mod:`~lkbench.sweep.backends` (local processes, Ray), :mod:`~lkbench.sweep.progress` (the live line)
and :mod:`~lkbench.sweep.driver` (:func:`run_sweep`); every name is importable from ``lkbench.sweep``.
"""

from __future__ import annotations

from lkbench.sweep.backends import (
    RAY_INSTALL,
    RAY_LEAN_ENVIRONMENT,
    WORKER_STOP_S,
    LocalBackend,
    RayBackend,
    open_backend,
    start_local_ray,
)
from lkbench.sweep.driver import SweepOutcomes, run_sweep
from lkbench.sweep.progress import _Progress
from lkbench.sweep.spec import LISTS, SweepError, SweepPolicy, SweepSpec, load_sweep, sweep_from_dict
from lkbench.sweep.tasks import Outcome, OutcomeState, Task, check_tasks, plan_tasks, run_task

__all__ = [
    "SweepSpec",
    "SweepPolicy",
    "SweepError",
    "Task",
    "Outcome",
    "OutcomeState",
    "SweepOutcomes",
    "LISTS",
    "load_sweep",
    "sweep_from_dict",
    "plan_tasks",
    "check_tasks",
    "run_task",
    "run_sweep",
    "open_backend",
    "LocalBackend",
    "RayBackend",
    "start_local_ray",
    "WORKER_STOP_S",
    "RAY_LEAN_ENVIRONMENT",
    "RAY_INSTALL",
    "_Progress",
]
