"""Run folders -> evaluations -> groups of seeds -> aggregates with intervals (``lkbench compare``).

An *evaluation* is one ``eval*.json`` of a finished run (its own scenario, or another one it was
driven on). Evaluations are grouped by (trained-on scenario, evaluated-on scenario, method); a
group only holds evaluations made under one protocol (budget, training steps, trials, evaluation
seeds), and everything that is left out is returned with the reason, never dropped silently.

Intervals are a stratified two-level bootstrap: seeds are resampled, and within each drawn seed
its trials are resampled, so the interval holds both the spread between training seeds and the
evaluation noise of each (with one seed it is that run's interval over trials).
"""

from __future__ import annotations

import math
import warnings
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from baselines.registry import UnknownMethod, get_method
from lkbench.errors import InputError
from lkbench.evaluation_logs import metric_logs
from lkbench.metrics import DRIVING_QUALITY_KEYS, METRIC_KEYS, bootstrap_draws, compute_metrics, percentile_interval
from lkbench.run_folder import EvaluationFiles, RunFolder, RunInputError, read_json_file, read_yaml_file
from lkbench.termination import EndReason

__all__ = [
    "Evaluation",
    "Group",
    "Aggregate",
    "LeftOut",
    "CompareInputError",
    "find_run_folders",
    "read_evaluations",
    "group_evaluations",
    "aggregate",
    "PairedDifference",
    "paired_difference",
    "unpaired_difference",
    "N_BOOT",
    "IQM_MIN_SEEDS",
]

N_BOOT = 2000
IQM_MIN_SEEDS = 4
"""Below 4 seeds rliable's 25 % trim at each end (rounded down) removes no seed: the IQM is the mean."""
INTERVAL_METRICS = tuple(k for k in METRIC_KEYS if k not in ("episodes", "steps"))


REQUIRED_KEYS = frozenset(
    {
        "method",
        "seed",
        "budget",
        "steps_trained",
        "scenario",
        "trials",
        "eval_seed_base",
        "lane_width_m",
        "target_speed_kmh",
    }
)
"""Keys an ``eval*.json`` needs to be compared (``trained_on`` defaults to ``scenario``). Its metrics are
not read: compare computes them again from the evaluation's logs (as the run did), so that an ``eval.json``
of an older lkbench, without the metrics added since, is compared on all of them."""


class CompareInputError(InputError):
    """Bad input to ``lkbench compare`` (exit 2): a path that is missing or holds no run folder."""


@dataclass(frozen=True)
class LeftOut:
    """Something ``compare`` did not use, and why."""

    what: str
    reason: str


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of one finished run: its identity, protocol and metrics; logs read on demand."""

    folder: Path
    suffix: str
    method: str
    seed: int
    budget: str
    steps_trained: int
    trained_on: str
    scenario: str
    trials: int
    eval_seed_base: int
    lane_width_m: float
    target_speed_kmh: float
    command: tuple[str, ...] = ()
    """The command that reruns the run (see :func:`rerun_command`); empty when none was recorded."""
    machines: tuple[str, ...] = ()
    """Where the run's parts worked (:func:`_machine_text` of each); only its first part's where
    ``machines_known`` is false (a run that an older lkbench resumed)."""
    machines_known: bool = True
    machines_detailed: bool = True
    """False where a part's record names no CPU model (an older lkbench's): whether two records
    are two machines is then not known."""
    wall_s: float = float("nan")
    outside: bool = False
    """An outside policy's (``lkbench eval --policy``): trained, if at all, outside lkbench."""
    train_levels: int | None = None
    """On a scenario family: how many of its training levels the run trained on; None: every one (or no family)."""
    levels: str | None = None
    """Which of a family's levels the evaluation drove: ``test`` or ``training``; None off a family."""
    base_method: str = ""
    """``method`` without its training-level count: the runs of every count of one method, as one line
    against the number of training levels."""
    registered_method: str = ""
    """The method's own name, without the settings that ``method`` shows (:func:`shown_method`)."""

    @property
    def label(self) -> str:
        return str(self.files.json_path)

    @property
    def files(self) -> EvaluationFiles:
        return EvaluationFiles(self.folder, self.suffix)

    @property
    def run(self) -> RunFolder:
        return RunFolder(self.folder)

    def logs(self) -> tuple[pd.DataFrame | None, pd.DataFrame]:
        """What the metrics need of this evaluation's logs: its per-trial log and, where that lacks the trial
        statistics (logs of an older lkbench), its per-step log (None otherwise; :func:`metric_logs`)."""
        return metric_logs(self.files)


def find_run_folders(paths: Iterable[Path]) -> tuple[list[Path], list[LeftOut]]:
    """Run folders named by ``paths`` (a run folder, or a folder of run folders); unfinished ones are left out.

    Raises :class:`CompareInputError` for a path that does not exist or holds no run folder at all.
    """
    folders: list[Path] = []
    left_out: list[LeftOut] = []
    for path in map(Path, paths):
        if not path.is_dir():
            raise CompareInputError(f"{path}: no such folder (allowed: run folders, or folders that hold them)")
        candidates = (
            [path] if RunFolder.holds_run(path) else sorted(p for p in path.iterdir() if RunFolder.holds_run(p))
        )
        if not candidates:
            raise CompareInputError(f"{path}: not a run folder and holds none (a run folder has a status.json)")
        for folder in candidates:
            try:
                state = RunFolder(folder).state()
            except RunInputError as exc:
                left_out.append(LeftOut(str(folder), str(exc)))
                continue
            if state == "complete":
                folders.append(folder)
            else:
                left_out.append(LeftOut(str(folder), f"not a finished run (state: {state})"))
    return folders, left_out


def _detailed(recorded: Any) -> bool:
    """Whether a machine record names the CPU model and its kernels' instruction set (older lkbench
    versions recorded only the architecture as the processor)."""
    return bool(recorded) and "kernels" in recorded


def _machine_text(recorded: Any) -> str:
    """One machine record (``config.yaml``'s ``machine``) as a line of text."""
    if not recorded:
        return "not recorded"
    processor = recorded["processor"] if _detailed(recorded) else f"{recorded['processor']} (CPU model not recorded)"
    kernels = (
        f"{recorded['kernels']} kernels{', native bf16' if recorded.get('native_bf16') else ''}, "
        if _detailed(recorded)
        else ""
    )
    gpu = f", {recorded['gpu']}" if "gpu" in recorded else ""
    return (
        f"{processor}, {kernels}{recorded['cpus']} CPUs, {recorded['torch_threads']} torch thread(s)"
        f"{gpu}, {recorded['platform']}"
    )


def read_evaluations(folders: Iterable[Path]) -> tuple[list[Evaluation], list[LeftOut]]:
    """Every evaluation (``eval.json``, ``eval-NAME.json``) of the finished runs in ``folders``."""
    evaluations: list[Evaluation] = []
    left_out: list[LeftOut] = []
    for folder in folders:
        run = RunFolder(folder)
        try:
            config = _readable_run(run)
        except RunInputError as exc:
            left_out.append(LeftOut(str(folder), str(exc)))
            continue
        parts = run.machines()
        recorded_machines: list[Any] = parts if parts is not None else [config.get("machine")]
        for files in run.evaluations():
            path, suffix = files.json_path, files.suffix
            try:
                data = read_json_file(path)
            except RunInputError as exc:
                left_out.append(LeftOut(str(path), str(exc).removeprefix(f"{path}: ")))
                continue
            missing = sorted(REQUIRED_KEYS - set(data))
            if not files.episodes_path.is_file():
                missing.append(files.episodes_path.name)
            if missing:
                again = f" --scenario {data.get('scenario')}" if suffix else ""
                left_out.append(
                    LeftOut(
                        str(path),
                        f"written by an older lkbench, without {', '.join(missing)}: "
                        f"rerun `lkbench eval {folder}{again} --replace` to make them",
                    )
                )
                continue
            try:
                # A compacted run (lkbench compact) keeps the step log of its own evaluation only.
                for log in [files.episodes_path] + [files.steps_path] * files.steps_path.is_file():
                    _check_parquet(log)
                evaluations.append(
                    Evaluation(
                        folder=folder,
                        suffix=suffix,
                        method=shown_method(str(data["method"]), config),
                        seed=int(data["seed"]),
                        budget=str(data["budget"]),
                        steps_trained=int(data["steps_trained"]),
                        trained_on=str(data.get("trained_on", data["scenario"])),
                        scenario=str(data["scenario"]),
                        trials=int(data["trials"]),
                        eval_seed_base=int(data["eval_seed_base"]),
                        lane_width_m=float(data["lane_width_m"]),
                        target_speed_kmh=float(data["target_speed_kmh"]),
                        command=rerun_command(config),
                        machines=tuple(map(_machine_text, recorded_machines)),
                        machines_known=parts is not None,
                        machines_detailed=all(map(_detailed, recorded_machines)),
                        wall_s=float(data.get("wall_s", "nan")),
                        outside="policy" in config,
                        train_levels=config.get("train_levels"),
                        levels=data.get("levels"),
                        base_method=shown_method(str(data["method"]), {**config, "train_levels": None}),
                        registered_method=str(data["method"]),
                    )
                )
            except RunInputError as exc:
                left_out.append(LeftOut(str(path), str(exc)))
            except (TypeError, ValueError) as exc:
                left_out.append(LeftOut(str(path), f"a value is not as lkbench wrote it ({exc})"))
    return evaluations, left_out


def rerun_command(config: dict) -> tuple[str, ...]:
    """The command a run folder's ``config.yaml`` recorded, with the learner's precision pinned when
    the command left it to ``auto``: ``auto`` picks bf16 on a CPU with AMX and fp32 elsewhere, so the
    bare command would train another run on another machine."""
    command = tuple(config.get("command") or ())
    precision = (config.get("method_settings") or {}).get("precision")
    if command[1:2] != ("run",) or precision is None or any(part.startswith("precision=") for part in command):
        return command
    return (*command, "--set", f"precision={precision}")


def shown_method(method: str, config: dict) -> str:
    """The name a run's evaluations are grouped and shown under: the method's, with ``(captioner C)``
    when it observes the captions and its scenario's captioner is not ``template`` (the default),
    ``(N training levels)`` when it trained on a scenario family's first N levels (not on every one), and
    ``(CAPS temporal T, spatial S)`` when it learned with the smoothness terms on (those that are),
    ``(headway reward M s)`` when its scenario's reward has the headway term (not the paper's reward), and
    ``(PID speed offset at V km/h)`` when it observes the PID feature and its scenario gives that a speed target."""
    levels = config.get("train_levels")
    shown = f"{method} ({levels} training level{'s' * (levels != 1)})" if levels is not None else method
    settings, scenario = config.get("method_settings") or {}, config.get("scenario") or {}
    caps = [f"{term} {settings[f'caps_{term}']:g}" for term in ("temporal", "spatial") if settings.get(f"caps_{term}")]
    if caps:
        shown += f" (CAPS {', '.join(caps)})"
    headway = (scenario.get("reward") or {}).get("headway")
    if headway:
        shown += f" (headway reward {headway['min_s']:g} s)"
    try:
        chosen = get_method(method)
    except UnknownMethod:  # an outside policy, named by its user, or a plugin not installed here
        return shown
    speed_target_kmh = (scenario.get("pid") or {}).get("speed_target_kmh")
    if speed_target_kmh and "pid" in chosen.observation:
        shown += f" (PID speed offset at {speed_target_kmh:g} km/h)"
    captioner = (scenario.get("semantic") or {}).get("captioner", "template")
    return f"{shown} (captioner {captioner})" if chosen.uses_semantic and captioner != "template" else shown


def _readable_run(run: RunFolder) -> dict:
    """The run's ``config.yaml``, having checked that it and ``train.csv`` can be read."""
    config = read_yaml_file(run.config_path)
    try:
        header = pd.read_csv(run.train_log_path, nrows=0).columns
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise RunInputError(f"{run.train_log_path}: not readable CSV ({exc})") from None
    if not {"timestep", "return"} <= set(header):
        raise RunInputError(f"{run.train_log_path}: no timestep and return columns (found: {', '.join(header)})")
    return config


def _check_parquet(path: Path) -> None:
    try:
        pq.read_metadata(path)
    except (OSError, ValueError) as exc:
        raise RunInputError(f"{path}: not a readable parquet file ({exc})") from None


@dataclass
class Group:
    """The seeds of one method trained on one scenario and evaluated on one, under one protocol."""

    trained_on: str
    scenario: str
    method: str
    evaluations: list[Evaluation] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return [e.seed for e in self.evaluations]

    @property
    def first(self) -> Evaluation:
        return self.evaluations[0]


T = TypeVar("T")


def _most_common(values: list[T]) -> T:
    # Ties go to the value met first, which is the first folder in sorted order.
    return Counter(values).most_common(1)[0][0]


def group_evaluations(evaluations: list[Evaluation]) -> tuple[list[Group], list[LeftOut]]:
    """Group evaluations by (trained on, evaluated on, method), one protocol per (trained on, evaluated on).

    The protocol of a (trained on, evaluated on) pair is the budget, trials and evaluation seed base
    most of its evaluations share, and the training steps most of its learned methods share
    (classical methods train 0 steps). Evaluations under another protocol, and a second evaluation
    of the same method and seed, are left out with the reason.
    """
    left_out: list[LeftOut] = []
    by_pair: dict[tuple[str, str], list[Evaluation]] = {}
    for e in evaluations:
        by_pair.setdefault((e.trained_on, e.scenario), []).append(e)
    groups: dict[tuple[str, str, str], Group] = {}
    for (trained_on, scenario), members in by_pair.items():
        protocol = _most_common([(e.budget, e.trials, e.eval_seed_base) for e in members])
        # An outside policy's own training steps are not lkbench's budget: they do not set or break the protocol.
        learned_steps = [e.steps_trained for e in members if e.steps_trained > 0 and not e.outside]
        steps = _most_common(learned_steps) if learned_steps else 0
        shared = sum((e.budget, e.trials, e.eval_seed_base) == protocol for e in members)
        for e in members:
            mismatch = []
            if e.budget != protocol[0]:
                mismatch.append(f"budget {e.budget}, not {protocol[0]}")
            if e.trials != protocol[1]:
                mismatch.append(f"{e.trials} trials, not {protocol[1]}")
            if e.eval_seed_base != protocol[2]:
                mismatch.append(f"evaluation seeds from {e.eval_seed_base}, not {protocol[2]}")
            if e.steps_trained > 0 and not e.outside and e.steps_trained != steps:
                mismatch.append(f"{e.steps_trained} training steps, not {steps}")
            if mismatch:
                left_out.append(
                    LeftOut(
                        e.label,
                        "; ".join(mismatch) + f" (the protocol of {shared} of the "
                        f"{len(members)} evaluations trained on {trained_on}, driven on {scenario})",
                    )
                )
                continue
            group = groups.setdefault((trained_on, scenario, e.method), Group(trained_on, scenario, e.method))
            twin = next((kept for kept in group.evaluations if kept.seed == e.seed), None)
            if twin is not None:
                left_out.append(LeftOut(e.label, f"seed {e.seed} of {e.method} already counted from {twin.folder}"))
                continue
            group.evaluations.append(e)
    return list(groups.values()), left_out


@dataclass(frozen=True)
class Aggregate:
    """A group's metrics over seeds: mean, its 95 % interval, per-seed values, IQM where seeds allow."""

    group: Group
    mean: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    per_seed: dict[str, list[float]]
    iqm: dict[str, float] | None = None
    iqm_ci95: dict[str, tuple[float, float]] | None = None
    mean_draws: dict[str, np.ndarray] = field(default_factory=dict)
    """The two-level bootstrap replicates of each interval metric's mean over seeds, (N_BOOT,) each:
    what ``ci95`` is the percentile interval of, kept for differences between methods."""
    iqm_draws: dict[str, np.ndarray] = field(default_factory=dict)
    """The same replicates of the IQM over seeds (what ``iqm_ci95`` is the interval of); empty below
    IQM_MIN_SEEDS seeds."""
    end_reasons: dict[str, float] = field(default_factory=dict)
    """The share of trials that ended for each :class:`EndReason` (every one, in its order), mean over seeds."""
    trial_draws: dict[str, np.ndarray] = field(default_factory=dict)
    """Each seed's bootstrap replicates over its trials of each interval metric, (seeds, N_BOOT), in the
    group's seed order: what the two-level replicates resample, kept for the paired differences."""


def _iqm(values: np.ndarray) -> np.ndarray:
    """Interquartile mean along the last axis: rliable's ``aggregate_iqm`` (scipy's 25 % ``trim_mean``) of
    each row, in one vectorised call (row by row it took 40 s for a 5-seed compare's bootstrap)."""
    # scipy takes ~0.5 s to import: only groups of 4 or more seeds need it.
    from scipy.stats import trim_mean

    return np.asarray(trim_mean(values, proportiontocut=0.25, axis=-1))


def _two_level(draws: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], rng) -> np.ndarray:
    """Replicates of ``statistic`` over seeds: ``draws`` is (seeds, n_boot) per-seed trial replicates."""
    n_seeds, n_boot = draws.shape
    seeds = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    columns = rng.integers(0, n_boot, size=(n_boot, n_seeds))
    return statistic(draws[seeds, columns])


def _nanmean(values: np.ndarray) -> np.ndarray:
    """The mean along the last axis of the values that are not NaN; NaN, without a warning, where all are."""
    with warnings.catch_warnings():  # a metric that no trial of the drawn seeds has a value for
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=-1)


def _harmonic_nanmean(values: np.ndarray) -> np.ndarray:
    """The harmonic mean along the last axis of the values that are not NaN, an infinite one counting 0 in the
    sum of reciprocals; infinite where all are, NaN where none is a value."""
    with np.errstate(divide="ignore"):  # a TTC of 0 (a crash) and a mean reciprocal of 0 (never closing in)
        return 1.0 / _nanmean(1.0 / values)


# The shortest TTC is a harmonic mean over the trials (the closest calls weigh most, and a trial that never closes
# in, an infinite TTC, counts for nothing): so is its mean over seeds, where one seed whose trials hardly closed in
# would swamp an arithmetic mean (thousands of seconds beside seeds of 2-4 s).
_SEED_MEANS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"ttc_min_s": _harmonic_nanmean}


def _seed_level(
    stacked: dict[str, list[np.ndarray]], per_seed: dict[str, list[float]], keys: list[str], with_iqm: bool, rng
) -> tuple[dict, dict, dict, dict, dict]:
    """For ``keys``: the replicates of the mean over seeds and their intervals, then (empty without
    ``with_iqm``) the IQM, its intervals and its replicates."""
    mean_draws = {k: _two_level(np.stack(stacked[k]), _SEED_MEANS.get(k, _nanmean), rng) for k in keys}
    ci = {k: percentile_interval(mean_draws[k]) for k in keys}
    if not with_iqm:
        return mean_draws, ci, {}, {}, {}
    iqm = {k: float(_iqm(np.asarray(per_seed[k]))) for k in keys}
    iqm_draws = {k: _two_level(np.stack(stacked[k]), _iqm, rng) for k in keys}
    return mean_draws, ci, iqm, {k: percentile_interval(iqm_draws[k]) for k in keys}, iqm_draws


def aggregate(group: Group, n_boot: int = N_BOOT, seed: int = 0) -> Aggregate:
    """Mean over seeds (the shortest TTC's harmonic, as over its trials) with a 95 % two-level bootstrap interval;
    IQM (rliable) from IQM_MIN_SEEDS seeds.

    A metric that the logs of some seed cannot give (the leader metrics of logs written before the
    leader was logged) is left out of the group's results.
    """
    per_seed: dict[str, list[float]] = {k: [] for k in METRIC_KEYS}
    stacked: dict[str, list[np.ndarray]] = {k: [] for k in INTERVAL_METRICS}
    shares = []
    for i, e in enumerate(group.evaluations):
        steps, episodes = e.logs()
        for k, value in compute_metrics(steps, episodes, e.lane_width_m, e.target_speed_kmh).items():
            per_seed[k].append(value)
        shares.append(episodes["end_reason"].value_counts(normalize=True))
        draws = bootstrap_draws(steps, episodes, e.lane_width_m, e.target_speed_kmh, n_boot, seed=seed + i)
        for k, values in draws.items():
            stacked[k].append(values)
    seeds = len(group.evaluations)
    per_seed = {k: v for k, v in per_seed.items() if len(v) == seeds}
    mean = {k: float(_SEED_MEANS[k](np.asarray(v)) if k in _SEED_MEANS else np.mean(v)) for k, v in per_seed.items()}
    with_iqm = seeds >= IQM_MIN_SEEDS
    core = [k for k in INTERVAL_METRICS if k not in DRIVING_QUALITY_KEYS]
    quality = [k for k in DRIVING_QUALITY_KEYS if k in per_seed]
    # The driving-quality metrics draw from a generator of their own: adding them left the others' intervals as
    # they were.
    mean_draws, ci, iqm, iqm_ci, iqm_draws = (
        {**a, **b}
        for a, b in zip(
            _seed_level(stacked, per_seed, core, with_iqm, np.random.default_rng(seed)),
            _seed_level(stacked, per_seed, quality, with_iqm, np.random.default_rng([seed, 1])),
        )
    )
    ends = pd.concat(shares, axis=1).reindex(list(EndReason)).fillna(0.0).mean(axis=1)
    end_shares = {str(r): float(ends[r]) for r in EndReason}
    trial_draws = {k: np.stack(stacked[k]) for k in [*core, *quality]}
    if not with_iqm:
        return Aggregate(group, mean, ci, per_seed, None, None, mean_draws, {}, end_shares, trial_draws)
    return Aggregate(group, mean, ci, per_seed, iqm, iqm_ci, mean_draws, iqm_draws, end_shares, trial_draws)


def unpaired_difference(first: Aggregate, second: Aggregate, key: str) -> tuple[float, float, float]:
    """``first``'s mean of ``key`` minus ``second``'s where the two are different runs: the difference of the means
    and the percentile interval of the differences of the two groups' two-level bootstrap replicates (drawn apart,
    as the runs were). NaN, NaN, NaN where either lacks ``key`` (logs that do not hold what it needs) or its mean
    is NaN: a seed without a value (no trial long enough for a smoothness window) still leaves replicates, drawn
    from the seeds that have one, but no difference of the means."""
    if key not in first.mean_draws or key not in second.mean_draws:
        return math.nan, math.nan, math.nan
    difference = first.mean[key] - second.mean[key]
    if math.isnan(difference):
        return math.nan, math.nan, math.nan
    low, high = percentile_interval(first.mean_draws[key] - second.mean_draws[key])
    return difference, low, high


@dataclass(frozen=True)
class PairedDifference:
    """One aggregate's metrics minus another's, over the seeds both hold (:func:`paired_difference`)."""

    seeds: list[int]
    mean: dict[str, float]
    """The mean over ``seeds`` of each seed's difference."""
    ci95: dict[str, tuple[float, float]]


def paired_difference(
    first: Aggregate, second: Aggregate, keys: Iterable[str], seed: int = 0
) -> PairedDifference | None:
    """``first`` minus ``second`` where both are evaluations of the same runs (a family's test and training
    levels): the mean over the seeds both hold of each seed's difference, with a 95 % interval from the
    two-level bootstrap of :func:`aggregate` drawing the same seeds for both and, within each drawn seed,
    each evaluation's own trial replicates independently. None where no seed is in both.

    :param first: the aggregate the difference starts from.
    :param second: the aggregate subtracted, made with the same ``n_boot``.
    :param keys: interval metrics; those that either aggregate lacks are left out.
    :param seed: fixes the resampling.
    """
    seeds = [s for s in first.group.seeds if s in second.group.seeds]
    if not seeds:
        return None
    rows = [first.group.seeds.index(s) for s in seeds], [second.group.seeds.index(s) for s in seeds]
    keys = [k for k in keys if k in first.trial_draws and k in second.trial_draws]
    n_boot = first.trial_draws[keys[0]].shape[1] if keys else 0
    rng = np.random.default_rng(seed)
    drawn = rng.integers(0, len(seeds), size=(n_boot, len(seeds)))
    columns = rng.integers(0, n_boot, size=(2, n_boot, len(seeds)))
    mean, ci = {}, {}
    for k in keys:
        a, b = first.trial_draws[k][rows[0]], second.trial_draws[k][rows[1]]
        mean[k] = float(np.mean(np.asarray(first.per_seed[k])[rows[0]] - np.asarray(second.per_seed[k])[rows[1]]))
        ci[k] = percentile_interval(_nanmean(a[drawn, columns[0]] - b[drawn, columns[1]]))
    return PairedDifference(seeds, mean, ci)
