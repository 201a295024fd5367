"""``lkbench sweep``: every (scenario, method, seed) run of a benchmark, on local processes or Ray.

One run folder per task, ``OUT/SCENARIO__METHOD__seedS``; an outside policy of ``policies`` is
evaluated on every scenario (as ``lkbench eval --policy`` with the sweep's budget), into
``OUT/SCENARIO__NAME__seedS``. A rerun skips finished runs, resumes
interrupted ones from their last checkpoint and starts failed ones again. Each task holds an
exclusive lock on its folder while it works (``OUT/.locks``), and a sweep holds one on ``OUT``, so
two sweeps on one folder refuse rather than interleave. The scheduling is an existing engine's: a
``concurrent.futures`` process pool, or Ray tasks of one CPU each.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from baselines.registry import all_methods
from lkbench.atomic import write_json
from lkbench.errors import InputError
from lkbench.output_paths import check_not_shipped, enclosing_run_folder
from lkbench.plan import BUDGETS, budget_scenario, parse_overrides, plan_from_folder, plan_run
from lkbench.policies import ALLOWED_SPECS, default_name, is_factory
from lkbench.protocol import EVAL_SEED_BASE
from lkbench.run_folder import RunFolder, exclusive_lock, read_json_file
from lkbench.scenario import SCENARIO_DIR, InputProblems, format_errors, load_scenario
from lkbench.stopping import interrupt_once_on_stop

__all__ = [
    "SweepSpec",
    "SweepPolicy",
    "SweepError",
    "Task",
    "Outcome",
    "SweepOutcomes",
    "load_sweep",
    "sweep_from_dict",
    "plan_tasks",
    "run_task",
    "run_sweep",
    "open_backend",
    "LocalBackend",
    "RayBackend",
    "start_local_ray",
    "RAY_LEAN_ENVIRONMENT",
    "RAY_INSTALL",
]

RAY_INSTALL = "pip install 'lkbench[ray]'"
log = logging.getLogger(__name__)


class SweepError(InputProblems):
    """A sweep that cannot start (exit 2)."""


class SweepPolicy(BaseModel):
    """An outside policy a sweep evaluates on each of its scenarios: the options of ``lkbench eval --policy``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: str = Field(description="SPEC: a stable-baselines3 model file or package.module:factory")
    name: str | None = Field(default=None, description="the method name it is compared under")
    algo: str | None = None
    vecnormalize: str | None = None
    observation: str | None = Field(default=None, description="a factory's keys, e.g. lidar,pid, or none")
    seed: int = Field(default=0, ge=0, lt=EVAL_SEED_BASE, description="the seed it was trained with")

    @field_validator("policy")
    @classmethod
    def _spec_exists(cls, spec: str) -> str:
        if not Path(spec).is_file() and not is_factory(spec):
            raise ValueError(f"no such file {spec!r} (allowed: {ALLOWED_SPECS})")
        return spec

    @field_validator("vecnormalize")
    @classmethod
    def _statistics_exist(cls, path: str | None) -> str | None:
        if path is not None and not Path(path).is_file():
            raise ValueError(f"no such file {path!r} (allowed: the VecNormalize statistics saved in training)")
        return path

    @property
    def shown_name(self) -> str:
        return self.name or default_name(self.policy)


class SweepSpec(BaseModel):
    """What a sweep runs: the fields of a sweep YAML file, and of ``lkbench sweep``'s options."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    methods: list[str] = Field(default_factory=list, description="at least one of methods and policies")
    policies: list[SweepPolicy] = Field(default_factory=list, description="outside policies to evaluate")
    scenarios: list[str] = Field(min_length=1, description="shipped scenario names or scenario files")
    seeds: list[int] = Field(min_length=1)
    budget: str = "smoke"
    out: str
    steps: int | None = Field(default=None, ge=1, description="training steps (default: the budget's)")
    trials: int | None = Field(default=None, ge=1, description="evaluation trials (default: the budget's)")
    eval_scenarios: list[str] = Field(default_factory=list, description="also drive every trained run on these")
    eval_trials: int | None = Field(default=None, ge=1, description="trials on eval_scenarios (default: trials)")
    eval_trials_per_scenario: dict[str, Annotated[int, Field(ge=1)]] = Field(
        default_factory=dict, description="trials on some of eval_scenarios, by name (the others: eval_trials)"
    )
    train_levels: list[int | None] = Field(
        default_factory=lambda: list[int | None]([None]),
        min_length=1,
        description="on scenario families: runs on the first N training levels for each N (null: every level)",
    )
    eval_training_levels: bool = Field(
        default=False, description="on scenario families: also drive every run on its training levels"
    )
    workers: int = Field(default=1, ge=1, le=256)
    threads: int = Field(default=1, ge=1, description="cores each run may use (torch threads, evaluation processes)")
    backend: Literal["local", "ray"] = "local"
    address: str | None = Field(default=None, description="Ray cluster to join (default: start a local one)")
    compare: bool = True
    set: list[str] = Field(default_factory=list, description="--set KEY=VALUE overrides given to every run")

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, methods: list[str]) -> list[str]:
        known = all_methods()
        unknown = [m for m in methods if m not in known]
        if unknown:
            raise ValueError(f"unknown method(s) {', '.join(unknown)} (allowed: {', '.join(known)})")
        return methods

    @model_validator(mode="after")
    def _something_to_run(self) -> SweepSpec:
        if not self.methods and not self.policies:
            raise ValueError("methods, policies: both empty (allowed: at least one method or outside policy)")
        names = [(p.shown_name, p.seed) for p in self.policies]
        clashes = sorted({name for name, seed in names if names.count((name, seed)) > 1 or name in all_methods()})
        if clashes:
            raise ValueError(
                f"policies: {', '.join(clashes)} named twice with one seed, or as a method (allowed: a name of "
                "their own for each, with name: ...)"
            )
        return self

    @model_validator(mode="after")
    def _trials_of_listed_scenarios(self) -> SweepSpec:
        unlisted = [name for name in self.eval_trials_per_scenario if name not in self.eval_scenarios]
        if unlisted:
            raise ValueError(
                f"eval_trials_per_scenario: {', '.join(unlisted)} not in eval_scenarios (allowed: "
                f"{', '.join(self.eval_scenarios) or 'none: eval_scenarios is empty'})"
            )
        return self

    @field_validator("seeds")
    @classmethod
    def _training_seeds(cls, seeds: list[int]) -> list[int]:
        bad = [s for s in seeds if not 0 <= s < EVAL_SEED_BASE]
        if bad:
            raise ValueError(f"seed(s) {bad} (allowed: 0..{EVAL_SEED_BASE - 1}; higher seeds are kept for evaluation)")
        return seeds

    @field_validator("budget")
    @classmethod
    def _known_budget(cls, budget: str) -> str:
        if budget not in BUDGETS:
            raise ValueError(f"{budget!r} (allowed: {', '.join(BUDGETS)})")
        return budget

    @field_validator("scenarios", "eval_scenarios")
    @classmethod
    def _scenario_files_exist(cls, scenarios: list[str]) -> list[str]:
        missing = [s for s in scenarios if not Path(s).is_file() and not (SCENARIO_DIR / f"{s}.yaml").is_file()]
        if missing:
            raise ValueError(f"no scenario file or shipped scenario {', '.join(missing)} (see `lkbench scenarios`)")
        return scenarios


LISTS = ("methods", "scenarios", "seeds", "eval_scenarios", "train_levels")
"""The sweep's lists: a name given twice would be run twice into one folder, so repeats are dropped."""


def sweep_from_dict(data: dict, source: str) -> SweepSpec:
    """Validate a sweep; raises :class:`SweepError` with one ``SOURCE: field: problem (allowed)`` line each.

    A method, scenario or seed listed twice is kept once, with a note in the log.
    """
    data = dict(data)
    for key in LISTS:
        values = data.get(key)
        if isinstance(values, list):
            unique = list(dict.fromkeys(map(_hashable, values)))
            if len(unique) < len(values):
                repeated = sorted({str(v) for v in unique if values.count(v) > 1})
                log.info("%s: %s: %s listed more than once; each is run once", source, key, ", ".join(repeated))
                data[key] = unique
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise SweepError(format_errors(exc, source, SweepSpec)) from None


def _hashable(value):
    # YAML may give a mapping or list where a name belongs; validation reports it, dedup must not crash.
    return value if isinstance(value, (str, int, float, bool, type(None))) else repr(value)


def load_sweep(path: Path, overrides: dict | None = None) -> SweepSpec:
    """A sweep YAML file, with ``overrides`` (the command line's options) on top, validated."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError([f"{path}: file not found"]) from None
    except yaml.YAMLError as exc:
        raise SweepError([f"{path}: not valid YAML: {exc}".replace("\n", " ")]) from None
    if not isinstance(data, dict):
        raise SweepError([f"{path}: a sweep file is a mapping of fields (methods, scenarios, seeds, ...)"])
    return sweep_from_dict({**data, **(overrides or {})}, str(path))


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


OutcomeState = Literal["done", "skipped", "failed", "locked"]


@dataclass(frozen=True)
class Outcome:
    """What a task did: ``done`` (trained or evaluated now), ``skipped`` (finished before), ``failed``,
    ``locked`` (another process holds the folder)."""

    folder: str
    state: OutcomeState
    wall_s: float = 0.0
    detail: str = ""


class SweepOutcomes(list[Outcome]):
    """:func:`run_sweep`'s outcomes, one per task in order, and the comparison its spec asked for:
    ``comparison``, the summary.md of ``OUT/comparison``, where one was made; ``comparison_problem``,
    why not, where compare refused (both None: not asked for, or every run failed)."""

    comparison: Path | None = None
    comparison_problem: str | None = None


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
                plan_run(
                    task.method,
                    loaded[task.scenario],
                    steps=task.steps,
                    seed=task.seed,
                    budget=task.budget,
                    overrides=list(task.overrides),
                    eval_trials=task.trials,
                    train_levels=task.train_levels,
                    threads=task.threads,
                )
            else:
                _, changes = parse_overrides([pair for pair in task.overrides if pair.startswith("scenario.")])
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
    from lkbench.outside import evaluate_policy  # torch: in the workers, not the sweep's driver
    from lkbench.policies import load_outside_policy, parse_observation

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
    scenario_changes = [pair for pair in task.overrides if pair.startswith("scenario.")]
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
        plan = plan_run(
            task.method,
            load_scenario(task.scenario),
            steps=task.steps,
            seed=task.seed,
            budget=task.budget,
            overrides=list(task.overrides),
            eval_trials=task.trials,
            command=tuple(command),
            train_levels=task.train_levels,
            threads=task.threads,
        )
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
    from lkbench.protocol import evaluate_run, training_levels_evaluation  # torch: in the workers only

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
                if not run.evaluation(scenario.name).episodes_path.is_file():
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


def start_local_ray(cpus: int) -> None:
    """Start a local Ray instance of ``cpus`` CPUs in this process, lean (see ``RAY_LEAN_ENVIRONMENT``)."""
    import ray

    for name, value in RAY_LEAN_ENVIRONMENT.items():
        os.environ.setdefault(name, value)
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)


class RayBackend:
    """Ray tasks of 1 CPU (and 1 GPU where the cluster has GPUs).

    A Ray instance this process already runs is used (and left running); else ``address`` joins
    a cluster, or without one a local instance of ``workers`` CPUs is started (and shut down).
    """

    def __init__(self, workers: int, address: str | None):
        try:
            import ray
        except ImportError:
            raise SweepError([f"--backend ray: Ray is not installed (install it with: {RAY_INSTALL})"]) from None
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
        progress = _Progress(len(tasks), spec.workers)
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
