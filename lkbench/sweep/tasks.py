"""A sweep's tasks: planned from its spec (one run folder per scenario, method or outside policy, seed and
count of training levels), checked before the first starts, and one task run to completion in a worker under
the exclusive lock of its folder (train or resume, or evaluate an outside policy; then the other evaluations).
"""

from __future__ import annotations

import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lkbench.errors import InputError
from lkbench.output_paths import check_not_shipped, enclosing_run_folder
from lkbench.outside import evaluate_policy
from lkbench.plan import RunPlan, budget_scenario, parse_overrides, plan_from_folder, plan_run
from lkbench.policies import is_factory, load_outside_policy, parse_observation
from lkbench.protocol import evaluate_run, training_levels_evaluation
from lkbench.run_folder import RunFolder, read_json_file
from lkbench.scenario import InputProblems, Scenario, load_scenario
from lkbench.sweep.spec import SweepError, SweepPolicy, SweepSpec

__all__ = ["Task", "OutcomeState", "Outcome", "plan_tasks", "check_tasks", "run_task"]


@dataclass(frozen=True)
class Task:
    """One run of a sweep, everything a worker needs (picklable, so it can cross to any node)."""

    method: str
    scenario: str
    seed: int
    folder: str
    budget: str
    steps: int | None
    trials: int | None
    eval_scenarios: tuple[tuple[str, int | None], ...]  # each with its trials (None: the run's own count)
    overrides: tuple[str, ...]
    shown_folder: str  # the folder under --out as the user gave it, for the recorded command
    policy: SweepPolicy | None = None  # an outside policy to evaluate, not a method to train
    train_levels: int | None = None  # on a scenario family: its first N training levels (None: every one)
    eval_training_levels: bool = False  # on a scenario family: also evaluated on the levels it trained on
    threads: int = 1  # cores the run may use

    @property
    def name(self) -> str:
        return Path(self.folder).name

    @property
    def scenario_overrides(self) -> list[str]:
        """The ``scenario.`` ones of its ``set`` overrides: all an outside policy's evaluation takes."""
        return [pair for pair in self.overrides if pair.startswith("scenario.")]


OutcomeState = Literal["done", "skipped", "failed", "locked"]


@dataclass(frozen=True)
class Outcome:
    """What a task did: ``done`` (trained or evaluated now), ``skipped`` (finished before), ``failed``,
    ``locked`` (another process holds the folder)."""

    folder: str
    state: OutcomeState
    wall_s: float = 0.0
    detail: str = ""


def _scenario_stem(scenario: str) -> str:
    return Path(scenario).stem if Path(scenario).suffix in (".yaml", ".yml") else scenario


def plan_tasks(spec: SweepSpec) -> list[Task]:
    """The sweep's tasks, scenario-major, in the order given: the methods' runs, then the outside policies'."""
    # Absolute folders: a Ray task on another node writes to the same (shared) path.
    out = Path(spec.out).resolve()
    tasks = []
    for scenario in spec.scenarios:
        runs: list[tuple[str, int, SweepPolicy | None, int | None]] = [
            (m, s, None, n) for m in spec.methods for s in spec.seeds for n in spec.train_levels
        ]
        runs += [(p.shown_name, p.seed, p, None) for p in spec.policies]
        for method, seed, policy, levels in runs:
            name = f"{_scenario_stem(scenario)}__{method.replace(':', '-')}__seed{seed}"
            name += f"__levels{levels}" if levels is not None else ""
            tasks.append(
                Task(
                    method,
                    scenario,
                    seed,
                    str(out / name),
                    spec.budget,
                    spec.steps,
                    spec.trials,
                    tuple(
                        (name, spec.eval_trials_per_scenario.get(name, spec.eval_trials))
                        for name in spec.eval_scenarios
                    ),
                    tuple(spec.set),
                    str(Path(spec.out) / name),
                    policy,
                    levels,
                    spec.eval_training_levels,
                    spec.threads,
                )
            )
    return tasks


def _plan(task: Task, scenario: Scenario, command: tuple[str, ...] = ()) -> RunPlan:
    """The plan of a method's task on its loaded ``scenario``, as ``lkbench run`` makes it (raises as it does)."""
    return plan_run(
        task.method,
        scenario,
        steps=task.steps,
        seed=task.seed,
        budget=task.budget,
        overrides=list(task.overrides),
        eval_trials=task.trials,
        command=command,
        train_levels=task.train_levels,
        threads=task.threads,
    )


def check_tasks(spec: SweepSpec, tasks: list[Task]) -> None:
    """Refuse a sweep any of whose runs would be refused, before the first starts: every scenario loads,
    every run's plan (method, budget, steps, trials, ``set`` values on that scenario) is valid, and ``out``
    is a folder that can hold run folders. Raises :class:`SweepError` with one line per problem."""
    problems: list[str] = []
    try:
        check_not_shipped(Path(spec.out), "out")
        outer = enclosing_run_folder(Path(spec.out))
        if outer is not None:
            problems.append(f"out: {spec.out} is inside the run folder {outer} (allowed: a folder outside run folders)")
    except InputError as exc:
        problems.append(str(exc))
    cores = os.cpu_count() or 1
    if spec.backend == "local" and spec.workers * spec.threads > cores:
        problems.append(
            f"workers x threads: {spec.workers} x {spec.threads} (allowed: at most this machine's {cores} cores)"
        )
    loaded = {}
    for name in dict.fromkeys([*spec.scenarios, *spec.eval_scenarios]):
        try:
            loaded[name] = load_scenario(name)
        except InputProblems as exc:
            problems.extend(exc.problems)
    for task in tasks:
        if task.scenario not in loaded:
            continue
        try:
            if task.policy is None:
                _plan(task, loaded[task.scenario])
            else:
                _, changes = parse_overrides(task.scenario_overrides)
                budget_scenario(loaded[task.scenario], task.budget, changes)
        except InputProblems as exc:
            problems.extend(f"{task.name}: {line}" for line in exc.problems)
        except InputError as exc:
            problems.append(f"{task.name}: {exc}")
    if problems:
        raise SweepError(list(dict.fromkeys(problems)))


def _record_failure(run: RunFolder, exc: Exception) -> None:
    """A run that could not even start (a broken scenario, bad settings, a policy that does not load):
    its error goes into its own folder."""
    if run.state() is None:
        run.path.mkdir(parents=True, exist_ok=True)
        run.write_status("failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())


def _evaluate_outside(task: Task, policy: SweepPolicy, folder: Path) -> OutcomeState:
    """An outside policy's task: evaluated unless complete (an unfinished evaluation is made again)."""
    run = RunFolder(folder)
    if run.state() == "complete":
        return "skipped"
    if folder.exists():
        shutil.rmtree(folder)
    options = {
        "--name": policy.name,
        "--algo": policy.algo,
        "--vecnormalize": policy.vecnormalize,
        "--observation": policy.observation,
        "--seed": str(policy.seed),
        "--trials": None if task.trials is None else str(task.trials),
    }
    command = ["lkbench", "eval", "--policy", policy.policy, "--scenario", task.scenario, "--budget", task.budget]
    command += [part for flag, value in options.items() if value is not None for part in (flag, value)]
    scenario_changes = task.scenario_overrides
    command += [part for pair in scenario_changes for part in ("--set", pair)] + ["--out", task.shown_folder]
    try:
        loaded = load_outside_policy(
            str(Path(policy.policy).resolve()) if not is_factory(policy.policy) else policy.policy,
            policy.algo,
            Path(policy.vecnormalize).resolve() if policy.vecnormalize else None,
            None if policy.observation is None else parse_observation(policy.observation),
        )
        evaluate_policy(
            loaded,
            load_scenario(task.scenario),
            folder,
            trials=task.trials,
            name=policy.shown_name,
            seed=policy.seed,
            budget=task.budget,
            overrides=scenario_changes,
            command=tuple(command),
        )
    except Exception as exc:
        _record_failure(run, exc)
        raise
    return "done"


def _train_or_resume(task: Task, folder: Path) -> OutcomeState:
    from lkbench.runner import execute_run  # torch: in the workers, not the sweep's driver

    if task.policy is not None:
        return _evaluate_outside(task, task.policy, folder)
    run = RunFolder(folder)
    state = run.state()
    if state == "complete":
        return "skipped"
    if state in ("running", "interrupted") and run.config_path.is_file():
        # Nobody else holds the lock, so a "running" folder is a run whose process died.
        execute_run(plan_from_folder(folder), folder, show_progress=False, resume=True)
        return "done"
    if folder.exists():
        shutil.rmtree(folder)  # failed, or never got its config: start again
    command = [
        "lkbench",
        "run",
        "--method",
        task.method,
        "--scenario",
        task.scenario,
        "--budget",
        task.budget,
        "--seed",
        str(task.seed),
        "--out",
        task.shown_folder,
    ]
    command += (
        ["--steps", str(task.steps)] * (task.steps is not None)
        + ["--trials", str(task.trials)] * (task.trials is not None)
        + ["--train-levels", str(task.train_levels)] * (task.train_levels is not None)
        + ["--threads", str(task.threads)] * (task.threads != 1)
        + [part for pair in task.overrides for part in ("--set", pair)]
    )
    try:
        plan = _plan(task, load_scenario(task.scenario), tuple(command))
    except Exception as exc:
        _record_failure(run, exc)
        raise
    execute_run(plan, folder, show_progress=False)
    return "done"


def run_task(task: Task) -> Outcome:
    """Run one task to completion (train or resume, evaluate, evaluate on ``eval_scenarios``).

    Never raises: a failure is recorded in the folder's ``status.json`` (error and traceback) and
    returned as a ``failed`` outcome, so it does not stop the other tasks.
    """
    folder = Path(task.folder)
    run = RunFolder(folder)
    started = time.perf_counter()
    with run.lock() as mine:
        if not mine:
            return Outcome(task.folder, "locked", 0.0, "another process is running this folder")
        try:
            state: OutcomeState = _train_or_resume(task, folder)
            for other, trials in task.eval_scenarios:
                scenario = load_scenario(other)
                if not run.evaluation(scenario.name).finished():
                    trials = trials or read_json_file(run.evaluation().json_path)["trials"]
                    evaluate_run(folder, trials=trials, other=scenario, workers=task.threads)
                    state = "done"
            if task.eval_training_levels and task.policy is None:
                own = read_json_file(run.evaluation().json_path)
                trained_on = run.evaluation(training_levels_evaluation(own["scenario"]))
                if "levels" in own and not trained_on.finished():
                    evaluate_run(folder, trials=int(own["trials"]), on_training_levels=True, workers=task.threads)
                    state = "done"
            return Outcome(task.folder, state, time.perf_counter() - started)
        except Exception as exc:  # noqa: BLE001 - one run's failure must not stop the sweep
            return Outcome(task.folder, "failed", time.perf_counter() - started, f"{type(exc).__name__}: {exc}")
