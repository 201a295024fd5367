"""A sweep's backends, the engines that run its tasks: worker processes of a ``concurrent.futures`` pool
(:class:`LocalBackend`) or Ray tasks of one CPU each (:class:`RayBackend`), opened by :func:`open_backend`.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from lkbench.stopping import interrupt_once_on_stop
from lkbench.sweep.spec import SweepError
from lkbench.sweep.tasks import Outcome, Task, run_task

__all__ = [
    "LocalBackend",
    "RayBackend",
    "open_backend",
    "start_local_ray",
    "WORKER_STOP_S",
    "RAY_LEAN_ENVIRONMENT",
    "RAY_INSTALL",
]

RAY_INSTALL = "pip install 'lkbench[ray]'"


class LocalBackend:
    """Worker processes of a ``concurrent.futures`` pool (spawned: no torch state crosses a fork)."""

    def __init__(self, workers: int):
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=interrupt_once_on_stop
        )

    def submit(self, task: Task):
        return self.pool.submit(run_task, task)

    def wait(self, handles: list, timeout_s: float) -> list:
        done, _ = wait(handles, timeout=timeout_s, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle) -> Outcome:
        return handle.result()

    def close(self, interrupted: bool = False) -> None:
        """Shut the pool down; ``interrupted``: first ask every worker to stop its run (SIGTERM, which
        each run takes as Ctrl-C: it marks itself ``interrupted``), then wait, so none outlives the sweep."""
        workers = list((self.pool._processes or {}).values())
        if interrupted:
            for process in workers:
                if process.is_alive():
                    process.terminate()
        self.pool.shutdown(wait=not interrupted, cancel_futures=True)
        for process in workers:
            process.join(WORKER_STOP_S)
            if process.is_alive():
                process.kill()


WORKER_STOP_S = 180.0
"""How long an interrupted sweep waits for a worker to save its run's resume point (DDPG's holds its
replay buffer: gigabytes) and mark it ``interrupted`` before killing it."""


RAY_LEAN_ENVIRONMENT = {
    # Ray nices its workers (15 by default): beside any other busy process they would crawl.
    "RAY_worker_niceness": "0",
    # Task-event reports, metrics and event statistics cost CPU that a 2-core machine's runs need;
    # a sweep reads its progress from the run folders, not from Ray's dashboard.
    "RAY_task_events_report_interval_ms": "0",
    "RAY_enable_metrics_collection": "0",
    "RAY_event_stats": "0",
    "RAY_USAGE_STATS_ENABLED": "0",
}
"""Settings for the Ray instance a sweep starts itself; a variable the user has set wins."""


def _ray() -> Any:
    """Ray, imported on first use (an optional package); :class:`SweepError` where it is not installed."""
    try:
        import ray
    except ImportError:
        raise SweepError([f"--backend ray: Ray is not installed (install it with: {RAY_INSTALL})"]) from None
    return ray


def start_local_ray(cpus: int) -> None:
    """Start a local Ray instance of ``cpus`` CPUs in this process, lean (see ``RAY_LEAN_ENVIRONMENT``)."""
    ray = _ray()
    for name, value in RAY_LEAN_ENVIRONMENT.items():
        os.environ.setdefault(name, value)
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)


class RayBackend:
    """Ray tasks of 1 CPU (and 1 GPU where the cluster has GPUs).

    A Ray instance this process already runs is used (and left running); else ``address`` joins
    a cluster, or without one a local instance of ``workers`` CPUs is started (and shut down).
    """

    def __init__(self, workers: int, address: str | None):
        ray = _ray()
        self.ray = ray
        self.owned = not ray.is_initialized()
        if self.owned and address is None:
            start_local_ray(workers)
        elif self.owned:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
        self.remote = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=0)(run_task)

    def submit(self, task: Task):
        return self.remote.remote(task)

    def wait(self, handles: list, timeout_s: float) -> list:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout_s)
        return done

    def result(self, handle) -> Outcome:
        return self.ray.get(handle)

    def close(self, interrupted: bool = False) -> None:
        """Shut a Ray instance this backend started down (its tasks with it: their runs resume later)."""
        if self.owned:
            self.ray.shutdown()


def open_backend(backend: str, workers: int, address: str | None = None) -> LocalBackend | RayBackend:
    """Start the workers of a sweep: a ``local`` pool of ``workers`` processes, or ``ray`` (``address`` joins).

    ``run_sweep(spec, backend=...)`` runs on an open backend and leaves it open, so that several
    sweeps share one pool whose workers have already imported lkbench (``lkbench bench sweep``).
    Close it with ``.close()``. Raises :class:`SweepError` for Ray when Ray is not installed.
    """
    return RayBackend(workers, address) if backend == "ray" else LocalBackend(workers)
