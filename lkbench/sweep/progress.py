"""A sweep's live progress: one line of runs finished, running and failed, training steps/s and time left."""

from __future__ import annotations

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
    outcomes: list[Outcome] = field(default_factory=list)

    def line(self, running: list[Task], queued: list[Task]) -> str:
        counts = {
            state: sum(o.state == state for o in self.outcomes) for state in ("done", "skipped", "failed", "locked")
        }
        elapsed = time.perf_counter() - self.started
        # A resumed run's steps from before this sweep are not this sweep's speed.
        steps = sum(RunFolder(t.folder).steps_trained_since_start() for t in running)
        steps += sum(RunFolder(o.folder).steps_trained_since_start() for o in self.outcomes if o.state == "done")
        walls = [o.wall_s for o in self.outcomes if o.state == "done"]
        # Queued runs already finished will be skipped in no time: they add nothing to the time left.
        left = self.total - len(self.outcomes) - sum(RunFolder(t.folder).state() == "complete" for t in queued)
        eta = f", ~{sum(walls) / len(walls) * left / self.workers / 60:.0f} min left" if walls and left else ""
        return (
            f"sweep: {len(self.outcomes)}/{self.total} finished ({counts['done']} done, {counts['skipped']} "
            f"skipped, {counts['failed']} failed, {counts['locked']} locked), {len(running)} running, "
            f"{steps / max(elapsed, 1e-9):.0f} training steps/s{eta}"
        )
