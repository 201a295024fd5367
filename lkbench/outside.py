"""One outside policy under the benchmark's protocol (``lkbench eval --policy``): checked, evaluated and
written as a run folder that ``show``, ``compare``, ``eval DIR`` and ``sweep`` read like any other.

The policy (:mod:`lkbench.policies`) drives the protocol's trials (:func:`~lkbench.protocol.evaluate`)
on the scenario with the camera of ``--budget`` when one is given (as ``lkbench run`` trains there),
else with the scenario's own. Its run folder counts as trained on that scenario: ``lkbench eval DIR
--scenario OTHER`` drives it elsewhere with the same sensing. Its identity in ``compare`` is its name,
seed and budget (``none`` without one) with no training steps, as the classical controller's is.

A shipped agent (``agent:NAME``) is evaluated as ``lkbench eval DIR --scenario OTHER`` evaluates the run
it came from: the scenario supplies the road, traffic, ego, episode and conditions, the agent the
sensing, reward and termination it trained with (:data:`~lkbench.protocol.SENSING_SECTIONS`), its budget
and seed; without a scenario it drives its training scenario, so its committed evaluations repeat.
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path
from typing import Any

from baselines.registry import all_methods
from lkbench.atomic import atomic_path, write_with, write_yaml
from lkbench.output_paths import check_output_file
from lkbench.plan import BUDGETS, budget_scenario, evaluation_record, parse_overrides, provenance
from lkbench.policies import OutsidePolicy
from lkbench.protocol import (
    EVAL_SEED_BASE,
    SENSING_SECTIONS,
    checked_trials,
    evaluate,
    evaluation_identity,
    outside_driver,
)
from lkbench.run_folder import TRAIN_LOG_COLUMNS, RunFolder, RunInputError
from lkbench.scenario import Scenario, scenario_from_dict
from lkbench.shipped_agents import AgentCard

__all__ = ["evaluate_policy", "agent_scenario", "NO_BUDGET", "DEFAULT_TRIALS"]

NO_BUDGET = "none"
"""The budget an outside evaluation records without ``--budget``: the scenario's own camera."""
DEFAULT_TRIALS = 100
"""Trials without ``--trials`` or ``--budget`` (as ``lkbench eval DIR``)."""
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._:+-]{0,79}$")


def _checked_name(name: str) -> str:
    if not _NAME.match(name):
        raise RunInputError(
            f"--name: {name!r} (allowed: up to 80 letters, digits and . _ : + -, starting with a letter or digit)"
        )
    if name in all_methods():
        raise RunInputError(
            f"--name: {name!r} is a method of lkbench's (allowed: a name of your own, e.g. policy:{name}-mine)"
        )
    return name


def agent_scenario(agent: AgentCard, scenario: Scenario) -> Scenario:
    """``scenario`` as ``agent`` is evaluated on it: with the sensing, reward and termination it trained with."""
    data = scenario.to_dict()
    data.update({key: agent.scenario[key] for key in SENSING_SECTIONS})
    return scenario_from_dict(data, source=scenario.source)


def _agent_identity(agent: AgentCard, seed: int | None, budget: str | None) -> tuple[int, str]:
    """An agent's seed and budget: its own; another given one is refused (it would mislabel the agent)."""
    for flag, given, own in (("--seed", seed, agent.seed), ("--budget", budget, agent.budget)):
        if given is not None and given != own:
            raise RunInputError(
                f"{flag}: {given} for agent {agent.name}, which was trained with {flag[2:]} {own} (allowed: {own}, "
                "or leave it out)"
            )
    return agent.seed, agent.budget


def evaluate_policy(
    policy: OutsidePolicy,
    scenario: Scenario,
    out: Path,
    trials: int | None = None,
    name: str | None = None,
    seed: int | None = None,
    budget: str | None = None,
    overrides: list[str] | None = None,
    workers: int = 1,
    command: tuple[str, ...] = (),
    replace: bool = False,
    video: Path | None = None,
    video_trial: int = 0,
) -> dict[str, Any]:
    """Evaluate ``policy`` on ``scenario`` with the protocol and write the run folder ``out``; returns the
    evaluation (``eval.json``). Bad input is a :class:`RunInputError` raised before anything is written.

    :param trials: evaluation trials (default: the budget's, else :data:`DEFAULT_TRIALS`).
    :param name: the method name it is compared under (default ``policy:`` and the file's or factory's name).
    :param seed: the seed it was trained with, recorded for grouping (the trials' seeds are the protocol's);
        default an agent's own, else 0.
    :param budget: a budget of ``lkbench run`` whose camera it observes and whose runs it is compared with
        (an agent's own: it observes its training camera).
    :param overrides: ``scenario.section.field=value`` changes to the scenario (``--set``), as for a run.
    :param workers: processes that step a ``predict`` policy's environments (the results do not depend on it).
    :param replace: replace a finished run folder at ``out`` (one whose evaluation failed or was interrupted is
        started over without it: it holds no result), and an existing ``video``.
    :param video: an MP4 file (outside ``out``) to write the camera of trial ``video_trial`` to, driven again
        after the evaluation exactly as it drove it (:mod:`lkbench.trial_video`).
    :param video_trial: which of the evaluation's trials the video shows (its number in the logs).
    """
    from lkbench.semantic import check_semantic

    name = _checked_name(policy.default_name if name is None else name)
    if policy.agent is not None:
        seed, budget = _agent_identity(policy.agent, seed, budget)
    seed = policy.default_seed if seed is None else seed
    if not 0 <= seed < EVAL_SEED_BASE:
        raise RunInputError(f"--seed: {seed} (allowed: 0..{EVAL_SEED_BASE - 1}, the seed it was trained with)")
    settings, changes = parse_overrides(overrides or [])
    if settings:
        raise RunInputError(
            f"--set: {', '.join(settings)}: an outside policy has no settings (allowed: scenario.section.field=value)"
        )
    if policy.agent is not None:
        scenario = budget_scenario(agent_scenario(policy.agent, scenario), None, changes)
    else:
        scenario = budget_scenario(scenario, budget, changes)
    default_trials = BUDGETS[budget].eval_trials if budget is not None else DEFAULT_TRIALS
    trials = checked_trials(default_trials if trials is None else trials)
    check_semantic(scenario, captions="semantic" in policy.observation)
    method = policy.method(name)
    model = outside_driver(policy, method, scenario)
    if video is not None:
        video = _checked_video(Path(video), Path(out), replace)
        if not 0 <= video_trial < trials:
            raise RunInputError(f"--video-trial: {video_trial} (allowed: 0..{trials - 1}, a trial of this evaluation)")

    run = RunFolder(out)
    run.create(start_over=True, replace=replace)
    started = time.time()
    run.write_status("running", started_unix=started)
    with run.marking_failures(started):
        config = {
            "method": name,
            "family": "outside",
            "observation": list(policy.observation),
            "policy": policy.record,
            "method_settings": None,
            "seed": seed,
            "steps": policy.steps_trained,
            "budget": budget or NO_BUDGET,
            "captioner": scenario.semantic.captioner if "semantic" in policy.observation else None,
            "n_envs": 1,
            "device": "cpu",
            "evaluation": evaluation_record(trials),
            "scenario_source": scenario.source,
            "scenario": scenario.to_dict(),
            **provenance(command, workers),
        }
        write_yaml(run.config_path, config)
        if policy.record["kind"] == "model":
            copies = [(Path(policy.record["file"]), run.model_path)]
            if policy.record["vecnormalize"]:
                copies.append((Path(policy.record["vecnormalize"]["file"]), run.vecnormalize_path))
            for source, copy in copies:
                with atomic_path(copy) as tmp:
                    shutil.copyfile(source, tmp)
        write_with(run.train_log_path, lambda tmp: tmp.write_text(",".join(TRAIN_LOG_COLUMNS) + "\n"))
        result = evaluate(
            method,
            scenario,
            model,
            trials,
            run.evaluation(),
            evaluation_identity(config, method, policy.steps_trained),
            workers,
        )
        finished = time.time()
        run.write_status("complete", started_unix=started, finished_unix=finished, wall_s=finished - started)
    if video is not None:
        # After the folder is complete: the video is a view of one of its trials, not part of its result.
        from lkbench.trial_video import record_trial  # torch and the environment, as evaluate's

        record_trial(method, scenario, model, video, video_trial)
    return result


def _checked_video(video: Path, out: Path, replace: bool) -> Path:
    """``--video``: a new MP4 (or ``replace``) outside the run folder ``out``, whose files belong to its run."""
    resolved, folder = video.resolve(), out.resolve()
    if folder == resolved or folder in resolved.parents:
        raise RunInputError(
            f"--video: {video} is inside --out {out}, whose files belong to its run (allowed: a path outside it)"
        )
    return check_output_file(video, "--video", (".mp4",), replace)
