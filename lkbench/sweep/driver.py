"""The sweep's driver: :func:`run_sweep` holds the sweep's lock on ``OUT``, submits the tasks to a backend, at most
``workers`` at a time, logs their outcomes and the progress line, writes ``OUT/sweep.json`` and compares the run
folders where the spec asks.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from pathlib import Path

from lkbench.atomic import write_json
from lkbench.errors import InputError
from lkbench.run_folder import exclusive_lock
from lkbench.sweep.backends import LocalBackend, RayBackend, open_backend
from lkbench.sweep.progress import _Progress
from lkbench.sweep.spec import SweepError, SweepSpec
from lkbench.sweep.tasks import Outcome, Task, check_tasks, plan_tasks

__all__ = ["SweepOutcomes", "run_sweep"]

log = logging.getLogger(__name__)


class SweepOutcomes(list[Outcome]):
    """:func:`run_sweep`'s outcomes, one per task in order, and the comparison its spec asked for:
    ``comparison``, the summary.md of ``OUT/comparison``, where one was made; ``comparison_problem``,
    why not, where compare refused (both None: not asked for, or every run failed)."""

    comparison: Path | None = None
    comparison_problem: str | None = None


def run_sweep(
    spec: SweepSpec, progress_s: float = 10.0, show: bool = True, backend: LocalBackend | RayBackend | None = None
) -> SweepOutcomes:
    """Run every task of ``spec`` on its backend, at most ``workers`` at a time; returns the outcomes.

    ``backend``: an open one (see :func:`open_backend`) to run on and leave open; by default the
    sweep opens the backend ``spec`` names and closes it at the end.

    Writes ``OUT/sweep.json`` (the spec and every outcome) at the end; then, where ``spec.compare``
    and some run did not fail, compares the run folders of ``OUT`` into ``OUT/comparison`` (as
    ``lkbench compare OUT --out OUT/comparison``; a refusal is kept, not raised). Raises
    :class:`SweepError` if another sweep holds ``OUT`` or Ray is asked for and not installed.
    """
    out = Path(spec.out)
    if out.exists() and not out.is_dir():
        raise SweepError([f"--out: {out} is a file (allowed: a folder)"])
    tasks = plan_tasks(spec)
    check_tasks(spec, tasks)
    with exclusive_lock(out / ".locks" / "sweep.lock") as mine:
        if not mine:
            pid, _, command = (out / ".locks" / "sweep.lock").read_text().strip().partition(" ")
            raise SweepError(
                [
                    f"--out: {out} is in use by another sweep (process {pid}: {command}); wait for it, or give "
                    "another --out"
                ]
            )
        owned = backend is None
        if backend is None:
            backend = open_backend(spec.backend, spec.workers, spec.address)
        progress = _Progress(len(tasks), spec.workers, method_of={t.folder: t.method for t in tasks})
        queue: list[Task] = list(tasks)
        running: dict = {}  # backend handle -> its task
        first_submit = last_outcome = time.perf_counter()  # the loop submits its first tasks at once
        interrupted = True
        try:
            while queue or running:
                while queue and len(running) < spec.workers:
                    task = queue.pop(0)
                    running[backend.submit(task)] = task
                for handle in backend.wait(list(running), progress_s):
                    task = running.pop(handle)
                    try:
                        outcome = backend.result(handle)
                    except Exception as exc:  # noqa: BLE001 - the worker itself died (killed, out of memory)
                        outcome = Outcome(task.folder, "failed", 0.0, f"worker lost: {type(exc).__name__}: {exc}")
                    progress.outcomes.append(outcome)
                    last_outcome = time.perf_counter()
                    if show:
                        note = f": {outcome.detail}" if outcome.detail else ""
                        log.info("%s %s (%.0f s)%s", outcome.state, task.name, outcome.wall_s, note)
                if show:
                    log.info(progress.line(list(running.values()), queue))
            interrupted = False
        finally:
            if owned:
                backend.close(interrupted=interrupted)
            # tasks_wall_s: first submission to last outcome, the backend's start and shutdown left out.
            write_json(
                out / "sweep.json",
                {
                    "state": "interrupted" if interrupted else "finished",
                    "spec": spec.model_dump(),
                    "tasks_wall_s": last_outcome - first_submit,
                    "outcomes": [asdict(o) for o in progress.outcomes],
                    "unfinished": [t.folder for t in running.values()] + [t.folder for t in queue],
                },
            )
    outcomes = SweepOutcomes(progress.outcomes)
    if spec.compare and any(o.state != "failed" for o in outcomes):
        from lkbench.compare import compare  # matplotlib: in the sweep's driver, not its workers

        try:
            remake = ("lkbench", "compare", spec.out, "--out", f"{spec.out}/comparison")
            outcomes.comparison = compare([out], out / "comparison", command=remake).out / "summary.md"
        except InputError as exc:
            outcomes.comparison_problem = str(exc)
    return outcomes
