"""Each method's trial 0 beside ``pid``'s, for a comparison's page (``lkbench report DIR --clips``).

For every method trained and evaluated on one scenario of a comparison, trial 0 of the protocol is driven
again with the camera recorded (:func:`~lkbench.trial_video.drive_trial`) and written beside
``pid``'s drive of the same trial: one MP4 per method, ``DIR/clips/SCENARIO__METHOD.mp4``, the method on the
left, each panel under its label (:class:`~lkbench.video.SideBySide`). ``DIR/clips/clips.json`` records
what drove each clip, how each drive ended and whether the method's drive is the one its evaluation
logged as trial 0 (bit for bit on the kind of CPU it was evaluated on; elsewhere a learner may drift).

What drives a method, first found:

1. a shipped agent (``lkbench agents``) exported from one of its runs: the agent's card holds the run's
   whole configuration (method, seed, budget, steps, settings, captioner, scenario), all of which must
   match; every checkout and wheel holds its weights, checked against the card;
2. the first of its runs, in seed order, that can drive its evaluation again: a ``model.zip``, an outside
   policy's folder, a classical controller (no model).

``pid`` is driven from the comparison's ``pid`` run where it has one, else on the first clip's scenario.
"""

from __future__ import annotations

import logging
import re
import shlex
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from baselines.registry import METHODS, Method, method_label
from lkbench.atomic import write_json
from lkbench.errors import InputError
from lkbench.output_paths import check_output_folder
from lkbench.outside import agent_scenario
from lkbench.policies import load_outside_policy
from lkbench.protocol import EVAL_SEED_BASE, evaluation_identity, outside_driver, run_driver
from lkbench.run_folder import RunFolder, RunInputError, read_json_file
from lkbench.scenario import Scenario, scenario_from_dict
from lkbench.shipped_agents import AgentCard, shipped_agents
from lkbench.video import FirstEpisode, Mp4Writer, SideBySide

__all__ = ["CLIPS_DIR", "CLIPS_RECORD", "CLIPS_FORMAT", "CLIP_CRF", "REFERENCE", "make_clips", "read_clips"]

CLIPS_DIR = "clips"
"""The clips' folder in the comparison folder."""
CLIPS_RECORD = "clips.json"
CLIPS_FORMAT = "lkbench-clips/1"
CLIP_CRF = 30
"""x264's rate factor for the clips: the reference scenario's 60 s trial side by side (2 x 256 px, 10 fps) in
0.3-0.4 MB with the overlay's text still sharp; x264's default, 23, makes them about 1.6 times larger."""
REFERENCE = "pid"
"""The method every clip drives beside."""
_AGENT_KEYS = ("method", "seed", "budget", "steps", "method_settings", "captioner", "scenario")
"""What an agent's card and its run's ``config.yaml`` both hold: the run it came from matches on all."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Driver:
    """What drives one method's clip."""

    method: Method
    scenario: Scenario
    model: Any
    seed: int
    what: str
    """Said on the page: the shipped agent, the model file or the controller."""
    run: RunFolder | None
    """The run whose evaluation this drive repeats as trial 0; None for pid without a run of its own."""


def _agent_of(config: dict[str, Any], agents: dict[str, AgentCard]) -> AgentCard | None:
    return next((card for card in agents.values() if all(card.data.get(k) == config.get(k) for k in _AGENT_KEYS)), None)


def _agent_driver(card: AgentCard, run: RunFolder) -> _Driver:
    """The agent driven as ``lkbench eval --policy agent:NAME`` drives it on the scenario it trained on."""
    policy = load_outside_policy(f"agent:{card.path}")
    scenario = agent_scenario(card, card.training_scenario())
    method = policy.method(f"agent:{card.name}")
    return _Driver(method, scenario, outside_driver(policy, method, scenario), card.seed, f"agent {card.name}", run)


def _run_driver(run: RunFolder, config: dict[str, Any], method: Method, shown: str) -> _Driver:
    scenario = scenario_from_dict(config["scenario"], source=str(run.config_path))
    model = run_driver(run, method, scenario, evaluation_identity(config, method, 0))
    if "policy" in config:
        what = f"{config['policy']['spec']}, as evaluated in {shown}"
    elif method.trains:
        what = f"{shown}/model.zip"
    else:
        what = "its controller"
    return _Driver(method, scenario, model, int(config["seed"]), what, run)


def _driver(folder: Path, group: dict[str, Any], agents: dict[str, AgentCard]) -> tuple[_Driver | None, str]:
    """What drives ``group``'s clip (see the module's docstring), or None and why none can."""
    readable: list[tuple[RunFolder, dict[str, Any], Method, str]] = []
    for shown in group["runs"]:
        run = RunFolder(folder / shown)
        try:
            config, method = run.read_config()
        except RunInputError:
            continue
        readable.append((run, config, method, shown))
        card = _agent_of(config, agents)
        if card is not None:
            return _agent_driver(card, run), ""
    for run, config, method, shown in readable:
        if "policy" in config or not method.trains or run.model_path.is_file():
            return _run_driver(run, config, method, shown), ""
    if not readable:
        return None, "its run folders are not where the comparison found them"
    return None, "no model.zip in its run folders and no shipped agent of its runs"


def _same_drive(rollout: Any, run: RunFolder | None) -> bool | None:
    """Whether ``rollout`` is the trial 0 that ``run``'s evaluation logged (None: no log to hold it against)."""
    path = run.evaluation().steps_path if run is not None else None
    if path is None or not path.is_file():
        return None
    # A compacted log (lkbench compact) holds the steering only: compare what the log holds.
    compared = [c for c in ("offset_m", "steering") if c in pq.read_schema(path).names]
    logged = pd.read_parquet(path, columns=["trial", *compared])
    logged = logged[logged["trial"] == 0]
    driven = rollout.steps
    # The log's floats as it stores them (float32 since the compact logs), against the drive's cast alike.
    return len(driven) == len(logged) and all(
        np.allclose(driven[c].to_numpy().astype(logged[c].dtype), logged[c].to_numpy(), rtol=0, atol=1e-9)
        for c in compared
    )


def _summary(rollout: Any, run: RunFolder | None) -> dict[str, Any]:
    episode = rollout.episodes.iloc[0]
    return {
        "end_reason": str(episode["end_reason"]),
        "duration_s": round(float(rollout.steps["t"].iloc[-1]), 3),
        "rmse_m": float(rollout.metrics()["rmse_m"]),
        "repeats_log": _same_drive(rollout, run),
    }


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9.+-]+", "-", text.lower()).strip("-")


def read_clips(folder: Path) -> dict[str, Any] | None:
    """The clips' record of the comparison in ``folder``, None where it has none; refused where a clip is missing."""
    path = Path(folder) / CLIPS_DIR / CLIPS_RECORD
    if not path.is_file():
        return None
    try:
        record = read_json_file(path)
    except RunInputError as exc:
        raise InputError(str(exc)) from None
    if record.get("format") != CLIPS_FORMAT:
        raise InputError(
            f"{path}: format {record.get('format')!r} (allowed: {CLIPS_FORMAT}; remake with --clips --replace)"
        )
    missing = [clip["file"] for clip in record["clips"] if not (Path(folder) / clip["file"]).is_file()]
    if missing:
        raise InputError(
            f"{path}: {', '.join(missing)} missing (allowed: the clips as made; remake with --clips --replace)"
        )
    return record


def make_clips(
    folder: Path, record: dict[str, Any], replace: bool = False, command: Sequence[str] = ()
) -> dict[str, Any]:
    """Drive and write the clips of the comparison in ``folder`` and their record (``clips/clips.json``, last).

    :param folder: the comparison folder; its run folders are found through ``record`` (relative paths).
    :param record: the comparison's record (:func:`lkbench.report.read_record`).
    :param replace: make them again where ``clips/`` already holds a record (the old clips are removed).
    :param command: the command that asked for them, recorded as the way to make them again.
    :return: the clips' record.
    :raises InputError: ``clips/`` already holds clips and not ``replace``, or it cannot be written.
    """
    from lkbench.trial_video import drive_trial  # torch and the environment: not for reading clips

    out = check_output_folder(Path(folder) / CLIPS_DIR, "--clips", (CLIPS_RECORD,), replace)
    earlier = read_clips(folder) if replace else None
    (out / CLIPS_RECORD).unlink(missing_ok=True)  # a record only beside the clips it names
    agents = shipped_agents()
    clips: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    for trained_on in dict.fromkeys(g["trained_on"] for g in record["groups"]):
        home = [g for g in record["groups"] if g["trained_on"] == trained_on == g["scenario"]]
        drivers = []
        for group in home:
            if group["method"] == REFERENCE:
                continue
            driver, reason = _driver(Path(folder), group, agents)
            if driver is None:
                skipped.append(
                    {"trained_on": trained_on, "method": group["method"], "label": group["label"], "reason": reason}
                )
            else:
                drivers.append((group, driver))
        if not drivers:
            continue
        reference = next((g for g in home if g["method"] == REFERENCE), None)
        pid, _ = _driver(Path(folder), reference, agents) if reference is not None else (None, "")
        if pid is None:
            pid = _Driver(METHODS[REFERENCE], drivers[0][1].scenario, None, 0, "its controller", None)
        log.info("clips: %s driving trial 0 on %s", REFERENCE, trained_on)
        frames: list[np.ndarray] = []
        pid_rollout = drive_trial(pid.method, pid.scenario, pid.model, FirstEpisode(frames.append).on_step)
        right = _summary(pid_rollout, pid.run)
        for group, driver in drivers:
            name = f"{CLIPS_DIR}/{_slug(trained_on)}__{_slug(group['method'])}.mp4"
            log.info("clips: %s (%s) driving trial 0 on %s into %s", group["label"], driver.what, trained_on, name)
            labels = (f"{group['label']} seed {driver.seed}", method_label(REFERENCE))
            with Mp4Writer(Path(folder) / name, driver.scenario.episode.policy_hz, CLIP_CRF) as writer:
                beside = SideBySide(writer, frames, labels)
                rollout = drive_trial(driver.method, driver.scenario, driver.model, FirstEpisode(beside.append).on_step)
                beside.finish()
            clips.append(
                {
                    "trained_on": trained_on,
                    "method": group["method"],
                    "label": group["label"],
                    "seed": driver.seed,
                    "driver": driver.what,
                    "file": name,
                    "bytes": (Path(folder) / name).stat().st_size,
                    "frames": writer.frames,
                    "left": _summary(rollout, driver.run),
                    "right": right,
                }
            )
    kept = {clip["file"] for clip in clips}
    for clip in earlier["clips"] if earlier else []:
        if clip["file"] not in kept:
            (Path(folder) / clip["file"]).unlink(missing_ok=True)
    asked = list(command) or ["lkbench", "report", str(folder), "--clips"]
    made = {
        "format": CLIPS_FORMAT,
        "command": asked,
        "made": time.strftime("%Y-%m-%d %H:%M"),
        "eval_seed": EVAL_SEED_BASE,
        "clips": clips,
        "skipped": skipped,
    }
    write_json(out / CLIPS_RECORD, made)
    log.info("clips: wrote %d into %s (%s)", len(clips), out, shlex.join(asked))
    return made
