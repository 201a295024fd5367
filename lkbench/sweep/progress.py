"""A sweep's live progress: one line of runs finished, running and failed, training steps/s and time left."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

from lkbench.run_folder import RunFolder
from lkbench.sweep.tasks import Outcome, Task

__all__ = ["_Progress"]


@dataclass
class _Progress:
    """The live one-line view of a sweep: runs finished / running / failed, steps/s, time left."""

    total: int
    workers: int
    started: float = field(default_factory=time.perf_counter)
    started_unix: float = field(default_factory=time.time)
    outcomes: list[Outcome] = field(default_factory=list)
    method_of: dict[str, str] = field(default_factory=dict)  # each task's folder -> its method (or policy)

    def _part_here(self, folder: str) -> dict | None:
        """The status of a run that (re)started in this sweep, else None: one whose training finished in an
        earlier sweep only evaluates here, so its steps are not this sweep's and its wall is not a run's."""
        run = RunFolder(folder)
        status = run.read_status() if run.status_path.is_file() else {}
        return status if float(status.get("started_unix", 0.0)) >= self.started_unix else None

    def line(self, running: list[Task], queued: list[Task]) -> str:
        counts = {
            state: sum(o.state == state for o in self.outcomes) for state in ("done", "skipped", "failed", "locked")
        }
        elapsed = time.perf_counter() - self.started
        # A resumed run's steps from before this sweep are not this sweep's speed.
        done_here = [(o, part) for o in self.outcomes if o.state == "done" and (part := self._part_here(o.folder))]
        started = [t.folder for t in running if self._part_here(t.folder)] + [o.folder for o, _ in done_here]
        steps = sum(RunFolder(folder).steps_trained_since_start() for folder in started)
        # A resumed run's time is its earlier parts' and this one's: what a run still to do will take.
        walls: dict[str, list[float]] = {}
        for o, part in done_here:
            wall_s = o.wall_s + float(part.get("earlier_wall_s", 0.0))
            walls.setdefault(self.method_of.get(o.folder, ""), []).append(wall_s)
        every_wall = [wall for group in walls.values() for wall in group]
        # Queued runs already finished will be skipped in no time: they add nothing to the time left.
        to_do = running + [t for t in queued if RunFolder(t.folder).state() != "complete"]
        eta = ""
        if every_wall and to_do:
            # Each run still to do takes what the finished runs of its own method took (DDPG twice PPO's).
            left_s = sum(statistics.fmean(walls.get(t.method) or every_wall) for t in to_do)
            eta = f", ~{left_s / self.workers / 60:.0f} min left"
        return (
            f"sweep: {len(self.outcomes)}/{self.total} finished ({counts['done']} done, {counts['skipped']} "
            f"skipped, {counts['failed']} failed, {counts['locked']} locked), {len(running)} running, "
            f"{steps / max(elapsed, 1e-9):.0f} training steps/s{eta}"
        )
