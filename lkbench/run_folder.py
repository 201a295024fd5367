"""The run folder: the one owner of its file names, state, config, evaluations, checkpoints, training log and lock.

Layout::

    config.yaml           the resolved scenario, method settings, seed, versions, command
    status.json           {"state": running | complete | failed | interrupted, ...}; a resumed run's
                          earlier_wall_s: the time its earlier parts took (wall_s of a complete run counts it);
                          machines: where its parts worked, each machine once, in the order first used
    model.zip             the trained model (written once training has ended); an outside policy's model file
    vecnormalize.pkl      an outside policy's VecNormalize statistics, when it was given them
    train.csv             one row per training episode (TRAIN_LOG_COLUMNS): what it earned, how it ended
    diagnostics.csv       the learner's losses, KL, entropy per update; steering statistics (DIAGNOSTICS_COLUMNS)
    tb/                   TensorBoard
    checkpoints/          model_N_steps.zip (+ model_N_steps_vecnormalize.pkl with normalize_reward),
                          eval-N.json, eval_steps-N.parquet, eval_episodes-N.parquet: the model after N steps
                          (a checkpoint or, N = the run's steps, the final model) on the run's scenario
    resume/               model_N_steps.zip (+ its _vecnormalize.pkl) and, for DDPG, replay/ (its replay
                          buffer): where a run that was asked to stop (Ctrl-C, SIGTERM) was; removed once
                          training has ended
    eval.json, eval_steps.parquet, eval_episodes.parquet          on the scenario it was trained on
    eval-NAME.json, eval_steps-NAME.parquet, eval_episodes-NAME.parquet   driven on scenario NAME
    reevaluations/        eval-NAME-Ttrials[-PRECISION].json (+ its two logs): ``lkbench eval DIR`` of a
                          run that already holds its evaluation on NAME, with T trials (in PRECISION);
                          written beside the run's own, which stay as they were (``compare`` reads those)

An outside policy's folder (``lkbench eval --policy``) has the same files without ``tb/``,
``diagnostics.csv`` and ``checkpoints/``, its ``train.csv`` holding only the header, and
``config.yaml`` recording the policy under ``policy``.

And, beside it, ``PARENT/.locks/NAME.lock`` while a process works on it. Every file is written
atomically and ``status.json`` says ``complete`` only once the last one is in place, so a folder
whose state is anything else is never read as a finished run.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from baselines.registry import Method, UnknownMethod, get_method, outside_method
from lkbench.atomic import write_json
from lkbench.errors import InputError
from lkbench.output_paths import check_not_shipped, enclosing_run_folder

__all__ = [
    "RunFolder",
    "RunInputError",
    "EvaluationFiles",
    "TRAIN_LOG_COLUMNS",
    "TRAIN_LOG_TERMS",
    "DIAGNOSTICS_COLUMNS",
    "CONFIG_KEYS",
    "read_json_file",
    "read_yaml_file",
    "exclusive_lock",
    "normalizer_beside",
]

TRAIN_LOG_TERMS = ("lane", "center", "speed", "lidar", "headway")
"""The reward terms whose per-step mean over the episode ``train.csv`` holds (``mean_TERM_term``, unweighted, as
``info['rewards']`` reports them; ``headway`` empty where the scenario's reward has no such term)."""
TRAIN_LOG_COLUMNS = (
    "timestep",
    "return",
    "length",
    "mean_abs_offset_m",
    "mean_speed_kmh",
    "end_reason",
    *(f"mean_{term}_term" for term in TRAIN_LOG_TERMS),
)
"""Columns of ``train.csv``: one row per finished training episode. Runs of an lkbench before ``end_reason`` have
only the first five (a run resumed since has them empty in its earlier rows)."""
DIAGNOSTICS_COLUMNS = ("timestep", "name", "value")
"""Columns of ``diagnostics.csv``: one row per quantity the learner logged (``train/approx_kl``, ...)."""
CONFIG_KEYS = ("method", "method_settings", "seed", "steps", "budget", "evaluation", "scenario", "device", "n_envs")
"""Keys of ``config.yaml`` that resuming and re-evaluating a run read."""


class RunInputError(InputError):
    """Bad input to a run, or a run folder that cannot be used: the message names the value or file and
    what is allowed (exit 2)."""


def read_json_file(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; :class:`RunInputError` naming the file when it is unreadable or not an object."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunInputError(f"{path}: not readable JSON ({exc}) (allowed: the file as lkbench wrote it)") from None
    if not isinstance(data, dict):
        raise RunInputError(
            f"{path}: a JSON {type(data).__name__}, not an object (allowed: the file as lkbench wrote it)"
        )
    return data


def read_yaml_file(path: Path) -> dict[str, Any]:
    """A YAML mapping from ``path``; :class:`RunInputError` naming the file when it is unreadable or not a mapping."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise RunInputError(f"{path}: not readable YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict):
        raise RunInputError(f"{path}: not a mapping (allowed: the file as lkbench wrote it)")
    return data


@contextmanager
def exclusive_lock(lock_path: Path) -> Iterator[bool]:
    """Hold an exclusive, non-blocking lock on ``lock_path`` (yields False if someone else holds it).

    The kernel drops the lock when its process dies, even by SIGKILL, so it never goes stale.
    """
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        handle.seek(0)
        handle.truncate()
        # Who holds it, for the refusal another process prints: the pid, then the command.
        handle.write(f"{os.getpid()} {' '.join([os.path.basename(sys.argv[0]), *sys.argv[1:]])}\n")
        handle.flush()
        try:
            yield True
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def normalizer_beside(model_path: Path) -> Path:
    """The reward normaliser's statistics saved with the model ``model_N_steps.zip`` (``normalize_reward``)."""
    return model_path.with_name(f"{model_path.stem}_vecnormalize.pkl")


def _models_by_steps(folder: Path) -> list[tuple[int, Path]]:
    """``(N, model_N_steps.zip)`` of every such file in ``folder``, fewest steps first."""
    found = []
    for path in folder.glob("model_*_steps.zip"):
        middle = path.stem[len("model_") : -len("_steps")]
        if middle.isdigit():
            found.append((int(middle), path))
    return sorted(found)


def _newest_model(folder: Path) -> tuple[Path | None, int]:
    """The ``model_N_steps.zip`` in ``folder`` with the most steps, and N (None, 0 if none)."""
    found = _models_by_steps(folder)
    if not found:
        return None, 0
    steps, path = found[-1]
    return path, steps


@dataclass(frozen=True)
class EvaluationFiles:
    """The three files of one evaluation: ``suffix`` is "" on the run's own scenario, else ``-NAME``."""

    folder: Path
    suffix: str

    def finished(self) -> bool:
        """Whether the evaluation is there: its JSON (written last) and its episode log (its step log too,
        unless ``lkbench compact`` removed it)."""
        return self.json_path.is_file() and self.episodes_path.is_file()

    @property
    def json_path(self) -> Path:
        return self.folder / f"eval{self.suffix}.json"

    @property
    def steps_path(self) -> Path:
        return self.folder / f"eval_steps{self.suffix}.parquet"

    @property
    def episodes_path(self) -> Path:
        return self.folder / f"eval_episodes{self.suffix}.parquet"


class RunFolder:
    """One run's folder (see the module's docstring for its layout).

    :param path: the folder; it need not exist yet.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.config_path = self.path / "config.yaml"
        self.status_path = self.path / "status.json"
        self.model_path = self.path / "model.zip"
        self.vecnormalize_path = self.path / "vecnormalize.pkl"
        self.train_log_path = self.path / "train.csv"
        self.diagnostics_path = self.path / "diagnostics.csv"
        self.tensorboard_dir = self.path / "tb"
        self.checkpoints_dir = self.path / "checkpoints"
        self.resume_dir = self.path / "resume"
        self.reevaluations_dir = self.path / "reevaluations"
        self.replay_dir = self.resume_dir / "replay"

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    @staticmethod
    def holds_run(path: Path) -> bool:
        """Whether ``path`` is a run folder (it has a ``status.json``)."""
        return (Path(path) / "status.json").is_file()

    # --- state ------------------------------------------------------------------------------
    def state(self) -> str | None:
        """The ``state`` in ``status.json`` (running, complete, failed, interrupted), or None."""
        return self.read_status().get("state") if self.status_path.is_file() else None

    def read_status(self) -> dict[str, Any]:
        return read_json_file(self.status_path)

    def write_status(self, state: str, **fields: Any) -> None:
        write_json(self.status_path, {"state": state, **fields})

    @contextmanager
    def marking_failures(self, started_unix: float, **fields: Any) -> Iterator[None]:
        """Work on the folder; if the work raises, ``status.json`` says ``interrupted`` (Ctrl-C, SIGTERM)
        or ``failed`` (with the error and traceback) before the exception goes on; ``fields`` (what a
        resumed run carries on, such as ``resumed_from_step``) go into either."""
        try:
            yield
        except KeyboardInterrupt:
            self.write_status("interrupted", started_unix=started_unix, stopped_unix=time.time(), **fields)
            raise
        except Exception as exc:
            self.write_status(
                "failed",
                started_unix=started_unix,
                error=f"{type(exc).__name__}: {exc}",
                traceback=traceback.format_exc(),
                **fields,
            )
            raise

    def earlier_wall_s(self) -> float | None:
        """Seconds the unfinished run in this folder has worked so far, over all its parts, read before
        it is resumed: a part ends when it was stopped or, killed, at the folder's newest write. None
        where a part's time was not recorded (a run resumed by an lkbench that kept no time)."""
        status = self.read_status() if self.status_path.is_file() else {}
        if "started_unix" not in status or ("earlier_wall_s" not in status and not self._first_part(status)):
            return None
        ended = status.get("stopped_unix") or max(p.stat().st_mtime for p in self.path.rglob("*") if p.is_file())
        return float(status.get("earlier_wall_s", 0.0)) + max(0.0, ended - status["started_unix"])

    def _first_part(self, status: dict[str, Any]) -> bool:
        """Whether the part that wrote ``status`` (one of an lkbench that kept no ``earlier_wall_s``) was
        the run's first: it started from nothing and wrote ``config.yaml``, which resumed parts keep."""
        return not status.get("resumed_from_step") and (
            self.config_path.is_file() and self.config_path.stat().st_mtime >= status["started_unix"] - 1.0
        )

    def machines(self) -> list[dict[str, Any]] | None:
        """The machines (``config.yaml``'s ``machine`` records) the run's parts have worked on so far,
        each once, in the order first used; None where a part's was not recorded (a run that an lkbench
        older than ``machines`` resumed: only ``config.yaml``'s, its first part's, is known)."""
        status = self.read_status() if self.status_path.is_file() else {}
        if "machines" in status:
            return list(status["machines"])
        if "started_unix" not in status or not self._first_part(status):
            return None
        machine = read_yaml_file(self.config_path).get("machine")
        return [machine] if machine else None

    def wall_s(self) -> float | None:
        """Seconds a complete run took over all its parts; None where an older lkbench resumed it and
        kept only its last part's time."""
        status = self.read_status()
        if status.get("resumed_from_step") and "earlier_wall_s" not in status:
            return None
        return float(status["wall_s"]) if "wall_s" in status else None

    def require_folder(self) -> None:
        if not self.path.is_dir():
            what = "a file" if self.path.exists() else "no such folder"
            raise RunInputError(f"{self.path}: {what} (allowed: a run folder written by lkbench run)")

    def require_complete(self) -> None:
        """Refuse a folder whose run did not finish: only ``complete`` runs are read as results."""
        self.require_folder()
        state = self.state()
        if state != "complete":
            raise RunInputError(
                f"{self.path}: not a finished run (state: {state or 'no status.json'}) (allowed: a complete run folder)"
            )

    def check_new(self, start_over: bool = False, replace: bool | None = None) -> bool:
        """Refuse a folder for a new run that is a file, holds something, sits in lkbench's package or inside
        another run folder (``--out`` names it); returns whether an earlier run there is to be cleared.

        :param start_over: accept a run folder whose run failed or was interrupted (it holds no result), to
            start there again.
        :param replace: accept a run folder whose run finished (``--replace``); None where the command offers
            no ``--replace`` (the refusal does not name it).
        """
        out = self.path
        if out.exists() and not out.is_dir():
            raise RunInputError(f"--out: {out} is a file (allowed: a new or empty folder)")
        check_not_shipped(out, "--out")
        outer = enclosing_run_folder(out.parent)
        if outer is not None:
            raise RunInputError(
                f"--out: {out} is inside the run folder {outer} (allowed: a folder outside run folders)"
            )
        if not (out.is_dir() and any(out.iterdir())):
            return False
        state = self.state()
        if state is None:
            raise RunInputError(f"--out: {out} holds other files, not a run folder (allowed: a new or empty folder)")
        if not ((start_over and state in ("failed", "interrupted")) or (bool(replace) and state == "complete")):
            again = " or --replace" if state == "complete" and replace is not None else ""
            raise RunInputError(
                f"--out: {out} already holds a run (state: {state}) (allowed: a new or empty folder{again})"
            )
        return True

    def create(self, start_over: bool = False, replace: bool | None = None) -> None:
        """Make the folder of a new run, refused as :meth:`check_new` says; an earlier run it accepts is cleared."""
        out = self.path
        if self.check_new(start_over, replace):
            shutil.rmtree(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".lkbench-write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise self._unwritable(exc) from None

    def _unwritable(self, exc: OSError) -> RunInputError:
        return RunInputError(
            f"--out: cannot create or write {self.path} ({exc.strerror or exc}) (allowed: a folder you can write)"
        )

    def _lock_path(self) -> Path:
        resolved = self.path.resolve()
        return resolved.parent / ".locks" / f"{resolved.name}.lock"

    def lock(self):
        """The lock the folder is worked on under (``PARENT/.locks/NAME.lock``), by sweeps, ``run`` and
        ``run --resume``; :class:`RunInputError` where that file cannot be made."""
        lock_path = self._lock_path()
        try:
            lock_path.parent.mkdir(parents=True, exist_ok=True)
            lock_path.touch()
        except OSError as exc:
            raise self._unwritable(exc) from None
        return exclusive_lock(lock_path)

    def _lock_holder(self) -> str:
        """Who holds the lock, as its holder wrote it: ``process PID (COMMAND)``."""
        try:
            pid, _, command = self._lock_path().read_text().strip().partition(" ")
        except OSError:
            return "another process"
        return f"another process (pid {pid}: {command})" if pid.isdigit() else "another process"

    @contextmanager
    def claimed(self, flag: str) -> Iterator[None]:
        """Hold :meth:`lock` for a command given the folder by ``flag`` (``--out``, ``--resume``);
        :class:`RunInputError` when another process holds it."""
        with self.lock() as mine:
            if not mine:
                raise RunInputError(f"{flag}: {self.path} is being worked on by {self._lock_holder()}; wait for it")
            yield

    # --- config -----------------------------------------------------------------------------
    def read_config(self) -> tuple[dict[str, Any], Method]:
        """``config.yaml`` and the method it names (for an outside policy's folder, the row it is evaluated
        under); :class:`RunInputError` naming the file (and field) for a missing or unreadable file or an
        unknown method."""
        self.require_folder()
        path = self.config_path
        if not path.is_file():
            raise RunInputError(f"{path}: missing (allowed: a run folder that lkbench run started)")
        config = read_yaml_file(path)
        missing = [key for key in CONFIG_KEYS if key not in config]
        if missing:
            raise RunInputError(f"{path}: missing {', '.join(missing)} (allowed: the file as lkbench run wrote it)")
        if "policy" in config:
            return config, outside_method(str(config["method"]), tuple(config["observation"]), config["policy"]["spec"])
        try:
            return config, get_method(config["method"], where=f"{path}: method")
        except UnknownMethod as exc:
            raise RunInputError(str(exc)) from None

    # --- evaluations ------------------------------------------------------------------------
    def evaluation(self, scenario: str | None = None) -> EvaluationFiles:
        """The files of the evaluation on the run's own scenario (None) or on the scenario called ``scenario``."""
        return EvaluationFiles(self.path, f"-{scenario}" if scenario else "")

    def reevaluation(self, scenario: str, trials: int, precision: str | None) -> EvaluationFiles:
        """The files of a re-evaluation on ``scenario`` with ``trials`` trials (in ``precision``; None: as
        trained), kept beside the run's own evaluation on it."""
        return EvaluationFiles(
            self.reevaluations_dir, f"-{scenario}-{trials}trials" + (f"-{precision}" * bool(precision))
        )

    def evaluations(self) -> list[EvaluationFiles]:
        """Every evaluation whose ``eval*.json`` is present, the run's own first."""
        return [EvaluationFiles(self.path, p.stem[len("eval") :]) for p in sorted(self.path.glob("eval*.json"))]

    # --- training ---------------------------------------------------------------------------
    def checkpoint_path(self, steps: int) -> Path:
        return self.checkpoints_dir / f"model_{steps}_steps.zip"

    def checkpoints(self) -> list[tuple[int, Path]]:
        """``(N, model_N_steps.zip)`` of every checkpoint, oldest first."""
        return _models_by_steps(self.checkpoints_dir)

    def checkpoint_evaluation(self, steps: int) -> EvaluationFiles:
        """The files of the evaluation of the model after ``steps`` training steps (a checkpoint or the final model)."""
        return EvaluationFiles(self.checkpoints_dir, f"-{steps}")

    def checkpoint_evaluations(self) -> list[dict[str, Any]]:
        """The ``eval-N.json`` results of the checkpoint evaluations, by training steps."""
        results = [read_json_file(path) for path in self.checkpoints_dir.glob("eval-*.json")]
        return sorted(results, key=lambda result: result["steps_trained"])

    def last_checkpoint(self) -> tuple[Path | None, int]:
        """The newest checkpoint and its step count N (None, 0 if none)."""
        return _newest_model(self.checkpoints_dir)

    def resume_point(self) -> tuple[Path | None, int]:
        """The model a stopped run left in ``resume/`` and its step count N (None, 0 if none)."""
        return _newest_model(self.resume_dir)

    def write_resume_point(self, steps: int, write: Callable[[Path, Path], None]) -> None:
        """Replace ``resume/`` by a new resume point: ``write(model_path, replay_dir)`` fills a hidden
        folder beside it, which then takes its place, so a run killed meanwhile keeps the old one."""
        partial, stale = self.path / ".resume.partial", self.path / ".resume.stale"
        for leftover in (partial, stale):
            shutil.rmtree(leftover, ignore_errors=True)
        partial.mkdir()
        write(partial / f"model_{steps}_steps.zip", partial / self.replay_dir.name)
        if self.resume_dir.exists():
            self.resume_dir.rename(stale)
        partial.rename(self.resume_dir)
        shutil.rmtree(stale, ignore_errors=True)

    def drop_resume_point(self) -> None:
        """Remove ``resume/`` (training has ended: nothing resumes from it)."""
        shutil.rmtree(self.resume_dir, ignore_errors=True)

    def last_logged_step(self) -> int:
        """The latest timestep in ``train.csv`` (a running run's progress; 0 when there is none)."""
        try:
            with self.train_log_path.open("rb") as log:
                log.seek(max(0, log.seek(0, os.SEEK_END) - 200))
                last = log.read().decode(errors="ignore").strip().splitlines()[-1]
            return int(last.split(",")[0])
        except (OSError, IndexError, ValueError):
            return 0

    def steps_trained_since_start(self) -> int:
        """Timesteps this run has trained since it (re)started: a resumed run's earlier ones do not count."""
        start = int(self.read_status().get("resumed_from_step", 0)) if self.status_path.is_file() else 0
        return max(self.last_logged_step() - start, 0)
