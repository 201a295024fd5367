"""An evaluation's two logs as files: how they are written, read and compacted.

The per-step log is written with its floats as float32 (sub-micrometre for offsets, far below what any
metric resolves) and zstd-compressed; the per-episode log carries each trial's sufficient statistics
(:func:`lkbench.metrics.with_trial_statistics`, computed from the full-precision steps before they are
written), so that every metric and interval of the evaluation follows from the episode log alone,
bit-identical to the evaluation's own JSON.

:func:`compact_run` turns a finished run folder into what ``lkbench compare`` reads, for committing:
the run's own step log keeps :data:`COMPARED_STEP_COLUMNS` (the steering figure; steering as float16), every other
evaluation's step log (other scenarios, checkpoints, re-evaluations) goes; the episode logs and JSONs stay.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from lkbench.atomic import write_with
from lkbench.metrics import has_trial_statistics, with_trial_statistics
from lkbench.run_folder import EvaluationFiles, RunFolder, RunInputError, read_json_file

__all__ = [
    "COMPARED_STEP_COLUMNS",
    "CompactedRun",
    "write_logs",
    "read_episodes",
    "read_steps",
    "metric_logs",
    "compact_run",
]

COMPARED_STEP_COLUMNS = ("trial", "t", "steering")
"""The step-log columns that ``lkbench compare`` reads (the steering figure of the run's own scenario): all a
compacted run's own step log keeps."""
# The compacted steering feeds a box plot only (every metric comes from the trial statistics): float16 resolves
# 0.00024 rad (0.014 deg) at 0.3 rad and halves what float32 costs.
_COMPACT_DTYPES = {"t": np.float32, "steering": np.float16}
_COMPRESSION = "zstd"


def _parquet(frame: pd.DataFrame, path: Path) -> None:
    frame.to_parquet(path, index=False, compression=_COMPRESSION)


def _rewrite(path: Path, frame: pd.DataFrame) -> None:
    write_with(path, lambda tmp: _parquet(frame, tmp))


def _float32(steps: pd.DataFrame) -> pd.DataFrame:
    floats = [c for c in steps.columns if steps[c].dtype == np.float64]
    return steps.astype(dict.fromkeys(floats, np.float32))


def write_logs(
    files: EvaluationFiles, steps: pd.DataFrame, episodes: pd.DataFrame, lane_width_m: float, target_speed_kmh: float
) -> None:
    """Write an evaluation's step log (floats as float32) and its episode log with the trial statistics, atomically."""
    with_statistics = with_trial_statistics(steps, episodes, lane_width_m, target_speed_kmh)
    _rewrite(files.steps_path, _float32(steps))
    _rewrite(files.episodes_path, with_statistics)


def read_episodes(files: EvaluationFiles) -> pd.DataFrame:
    """The evaluation's episode log (one row per trial)."""
    return pd.read_parquet(files.episodes_path)


def read_steps(files: EvaluationFiles, columns: list[str] | None = None) -> pd.DataFrame:
    """The evaluation's step log (only ``columns``, where given); RunInputError naming what a compacted run lacks."""
    path = files.steps_path
    if not path.is_file():
        raise RunInputError(f"{path}: no step log (lkbench compact keeps only the run's own, as {_kept_text()})")
    if columns is not None:
        present = set(pq.read_schema(path).names)
        missing = [c for c in columns if c not in present]
        if missing:
            raise RunInputError(
                f"{path}: no column {', '.join(missing)} (a step log compacted by lkbench compact holds {_kept_text()})"
            )
    return pd.read_parquet(path, columns=columns)


def _kept_text() -> str:
    return ", ".join(COMPARED_STEP_COLUMNS)


def metric_logs(files: EvaluationFiles) -> tuple[pd.DataFrame | None, pd.DataFrame]:
    """What :mod:`lkbench.metrics` needs of an evaluation: its episode log, and its step log only where the
    episode log lacks the trial statistics (logs an older lkbench wrote); None in its place otherwise."""
    episodes = read_episodes(files)
    return (None if has_trial_statistics(episodes) else read_steps(files)), episodes


@dataclass
class CompactedRun:
    """What :func:`compact_run` did to one run folder."""

    folder: Path
    bytes_before: int
    """The size of the run's evaluation logs (every step and episode log) before."""
    bytes_after: int
    removed: list[Path] = field(default_factory=list)
    """The step logs removed."""
    unchanged: list[str] = field(default_factory=list)
    """Evaluations left as they were, each with why (their JSON lacks what the statistics need)."""


def _log_bytes(evaluations: list[EvaluationFiles]) -> int:
    logs = [path for files in evaluations for path in (files.steps_path, files.episodes_path)]
    return sum(path.stat().st_size for path in logs if path.is_file())


def _all_evaluations(run: RunFolder) -> list[EvaluationFiles]:
    """Every evaluation of the run: its own and other scenarios', its checkpoints', its re-evaluations'."""
    found = list(run.evaluations())
    for folder in (run.checkpoints_dir, run.reevaluations_dir):
        found += [EvaluationFiles(folder, p.stem[len("eval") :]) for p in sorted(folder.glob("eval*.json"))]
    return found


def _with_statistics(files: EvaluationFiles) -> str | None:
    """Give the evaluation's episode log its trial statistics where it lacks them; why not, where it cannot."""
    episodes = read_episodes(files)
    if has_trial_statistics(episodes):
        return None
    result = read_json_file(files.json_path)
    if not {"lane_width_m", "target_speed_kmh"} <= set(result):
        return f"{files.json_path.name} records no lane_width_m and target_speed_kmh"
    if not files.steps_path.is_file():
        return "no step log to compute the trial statistics from"
    steps = pd.read_parquet(files.steps_path)
    with_statistics = with_trial_statistics(steps, episodes, result["lane_width_m"], result["target_speed_kmh"])
    _rewrite(files.episodes_path, with_statistics)
    return None


def compact_run(folder: Path) -> CompactedRun:
    """Compact a finished run folder in place to what ``lkbench compare`` reads (see the module's docstring).

    Every episode log first gains the trial statistics (from its full step log), so its metrics stay exactly
    as they were; an evaluation whose statistics cannot be computed keeps its step log. Running it again
    changes nothing. Raises RunInputError for a folder that is not a finished run.
    """
    run = RunFolder(folder)
    run.require_complete()
    evaluations = _all_evaluations(run)
    done = CompactedRun(folder, _log_bytes(evaluations), 0)
    for files in evaluations:
        if not files.finished():
            continue
        why_not = _with_statistics(files)
        if why_not is not None:
            done.unchanged.append(f"{files.json_path.relative_to(folder)}: {why_not}")
        elif files == run.evaluation():
            compacted = (
                files.steps_path.is_file() and tuple(pq.read_schema(files.steps_path).names) == COMPARED_STEP_COLUMNS
            )
            if not compacted:  # (a missing one: read_steps names it)
                _rewrite(files.steps_path, read_steps(files, list(COMPARED_STEP_COLUMNS)).astype(_COMPACT_DTYPES))
        elif files.steps_path.is_file():
            files.steps_path.unlink()
            done.removed.append(files.steps_path)
    done.bytes_after = _log_bytes(evaluations)
    return done
