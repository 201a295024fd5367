"""The evaluation metrics from per-step and per-episode logs, with bootstrap intervals.

Step quantities (offsets, speeds, steering) are pooled over every step of every trial; rates and
completion are per episode. ``failure_rate`` counts every trial that ended in a failure
(:data:`lkbench.termination.FAILURES`): beside departures and collisions, a LiDAR-proximity end
(closing on the car ahead) and a stall, which the two narrower rates do not show. Both the point
estimates and the bootstrap go through the same per-trial sufficient statistics (counts, sums, sums
of squares, maxima), so a bootstrap resample of whole trials is a row of draw counts, and the sums
of all resamples are one matrix product.

The driving-quality metrics (:mod:`lkbench.driving_quality`) go through the same sums: the steering
rate and the lateral jerk pooled over steps like the offsets, the CAPS smoothness and the shortest
headway taken per trial and averaged over the trials that have one, the shortest time to collision
per trial and its harmonic mean over the trials with a leader. The headway metrics need the leader
columns, which logs written before them lack: there they are absent from the results (not zero, not NaN).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from lkbench import driving_quality as quality
from lkbench.termination import FAILURES

__all__ = [
    "METRIC_KEYS",
    "ADDED_METRIC_KEYS",
    "DRIVING_QUALITY_KEYS",
    "LEADER_METRIC_KEYS",
    "STEP_COLUMNS",
    "LEADER_COLUMNS",
    "EPISODE_COLUMNS",
    "TRIAL_STATISTIC_COLUMNS",
    "with_trial_statistics",
    "has_trial_statistics",
    "compute_metrics",
    "metrics_by_group",
    "bootstrap_draws",
    "bootstrap_ci",
    "percentile_interval",
]

METRIC_KEYS = (
    "episodes",
    "steps",
    "rmse_m",
    "std_m",
    "nrmse",
    "mean_abs_offset_m",
    "max_abs_offset_m",
    "departure_rate",
    "collision_rate",
    "failure_rate",
    "mean_speed_kmh",
    "speed_rmse_kmh",
    "steering_std",
    "completion",
    "steering_rate_rms_radps",
    "steering_smoothness_rad",
    "lateral_jerk_rms_mps3",
    "headway_min_s",
    "headway_under_1s_share",
    "ttc_min_s",
)
"""The metric names (of every ``--json`` output and ``eval.json``), in their order."""
DRIVING_QUALITY_KEYS = METRIC_KEYS[METRIC_KEYS.index("steering_rate_rms_radps") :]
"""The driving-quality metrics: steering smoothness and the following of the car ahead."""
LEADER_METRIC_KEYS = ("headway_min_s", "headway_under_1s_share", "ttc_min_s")
"""Metrics that need :data:`LEADER_COLUMNS`: absent where a step log lacks them."""
ADDED_METRIC_KEYS = ("failure_rate", *DRIVING_QUALITY_KEYS)
"""Metric names that an ``eval.json`` written by an older lkbench lacks (the leader metrics can be
computed again only from logs that hold the leader columns, the others from every log)."""

STEP_COLUMNS = ("trial", "t", "offset_m", "speed_kmh", "steering", "reward", "lidar_min_m")
"""Columns a per-step log must have (``caption`` is optional); ``t`` in seconds, ``steering`` in radians."""
LEADER_COLUMNS = ("leader_gap_m", "leader_speed_mps")
"""Optional step columns: the gap (m, bumper to bumper; NaN: no car ahead) to the car ahead in the ego's
lane and its speed (m/s), logged since the headway metrics exist."""
EPISODE_COLUMNS = ("trial", "departed", "collided", "completion", "steps", "end_reason")
"""Columns a per-episode log must have; ``completion`` is the fraction of route or time achieved,
``end_reason`` a :class:`lkbench.termination.EndReason` value."""

# Per-trial sums, one column each: step sums then episode flags. Offsets and steering are also
# summed shifted by their pooled mean (d*), so that the standard deviations avoid cancellation.
# offset2_in_lanes: offset^2 scaled by (lane_width_m / the episode's lane width)^2, so that a family's levels
# each count in their own lane widths (offset2 itself where every episode has lane_width_m).
_STEP_SUMS = (
    "count",
    "offset2",
    "offset2_in_lanes",
    "abs_offset",
    "doffset",
    "doffset2",
    "speed",
    "dspeed2",
    "dsteering",
    "dsteering2",
)
_LOGGED_EPISODE_SUMS = ("departed", "collided", "completion")  # read as logged; "failed" from end_reason
_EPISODE_SUMS = (*_LOGGED_EPISODE_SUMS, "failed")
# Driving quality: squared rates and their counts; per-trial values and a 1 for each trial that has one
# (the mean over those trials is then a ratio of sums); steps under the short headway; the inverse of
# each trial's shortest TTC and a 1 for each trial that had a leader (their ratio the harmonic mean).
_QUALITY_SUMS = (
    "steering_rate2",
    "steering_rates",
    "lateral_jerk2",
    "lateral_jerks",
    "smoothness",
    "smoothness_trials",
    "min_headway",
    "headway_trials",
    "short_headway_steps",
    "inverse_min_ttc",
    "led_trials",
)
# The signed offset (positive right), last so that the columns before it kept their places: where in its lane a
# group of trials drives (metrics_by_group's mean_offset_m).
_POSITION_SUMS = ("offset",)
_SUMS = _STEP_SUMS + _EPISODE_SUMS + _QUALITY_SUMS + _POSITION_SUMS
_SHORTEST_TTC_S = 1e-3  # an overlap's TTC of 0, floored: a finite inverse keeps the bootstrap's product finite
_COL = {name: i for i, name in enumerate(_SUMS)}

TRIAL_STATISTIC_COLUMNS = (
    *(f"stat_{name}" for name in _SUMS),
    "stat_max_abs_offset_m",
    "stat_leader_logged",
    "stat_lane_width_m",
    "stat_target_speed_kmh",
)
"""Episode-log columns that hold each trial's sufficient statistics (:func:`with_trial_statistics`): every
metric, interval and group follows from them without the step log. The last two record the lane width and
target speed they were computed against (``offset2_in_lanes`` and ``dspeed2`` depend on them)."""


def _check_columns(frame: pd.DataFrame, required: tuple[str, ...], what: str) -> None:
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise ValueError(
            f"{what} log: missing column(s) {', '.join(missing)} (required: {', '.join(required)}; "
            f"found: {', '.join(map(str, frame.columns)) or 'none'})"
        )
    if frame.empty:
        raise ValueError(f"{what} log: no rows (need at least one {what})")


def has_trial_statistics(episodes: pd.DataFrame) -> bool:
    """Whether an episode log carries :data:`TRIAL_STATISTIC_COLUMNS` (then the step log is not needed)."""
    return set(TRIAL_STATISTIC_COLUMNS) <= set(episodes.columns)


def with_trial_statistics(
    steps: pd.DataFrame, episodes: pd.DataFrame, lane_width_m: float, target_speed_kmh: float
) -> pd.DataFrame:
    """``episodes`` with :data:`TRIAL_STATISTIC_COLUMNS` added (replaced where present), computed from ``steps``.

    The statistics are the per-trial sums that :func:`compute_metrics`, :func:`metrics_by_group` and
    :func:`bootstrap_draws` reduce, so an evaluation's metrics from them are bit-identical to those from its
    step log; the centred sums (``stat_d*``) are centred on this evaluation's pooled means.
    """
    sums, max_abs, has_leader = _trial_stats_from_steps(steps, episodes, lane_width_m, target_speed_kmh)
    columns = {f"stat_{name}": sums[:, i] for name, i in _COL.items()}
    columns |= {
        "stat_max_abs_offset_m": max_abs,
        "stat_leader_logged": np.full(len(sums), has_leader),
        "stat_lane_width_m": np.full(len(sums), float(lane_width_m)),
        "stat_target_speed_kmh": np.full(len(sums), float(target_speed_kmh)),
    }
    return episodes.drop(columns=list(TRIAL_STATISTIC_COLUMNS), errors="ignore").assign(**columns)


def _trial_stats(
    steps: pd.DataFrame | None, episodes: pd.DataFrame, lane_width_m: float, target_speed_kmh: float
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Per-trial sums (n_trials, len(_SUMS)), largest |offset| (n_trials,), in the episodes' order, and
    whether the log has the leader columns (the leader sums are 0 where it has not): read from the episode
    log's trial statistics where it has them, else computed from ``steps``."""
    if not has_trial_statistics(episodes):
        if steps is None:
            raise ValueError("episode log: no trial statistics (stat_* columns), and no step log given")
        return _trial_stats_from_steps(steps, episodes, lane_width_m, target_speed_kmh)
    _check_columns(episodes, EPISODE_COLUMNS, "episode")
    for name, given in (("lane_width_m", lane_width_m), ("target_speed_kmh", target_speed_kmh)):
        recorded = episodes[f"stat_{name}"].to_numpy(dtype=float)
        if not np.all(recorded == float(given)):
            raise ValueError(
                f"episode log: trial statistics computed for {name} {recorded[0]:g}, asked for {float(given):g} "
                "(allowed: the evaluation's own, as its JSON records it)"
            )
    # C order, as computed: numpy sums a Fortran-ordered column pairwise, another rounding.
    sums = np.ascontiguousarray(episodes[[f"stat_{name}" for name in _SUMS]].to_numpy(dtype=float))
    leader = episodes["stat_leader_logged"].to_numpy(dtype=bool)
    return sums, episodes["stat_max_abs_offset_m"].to_numpy(dtype=float), bool(leader.all())


def _trial_stats_from_steps(
    steps: pd.DataFrame, episodes: pd.DataFrame, lane_width_m: float, target_speed_kmh: float
) -> tuple[np.ndarray, np.ndarray, bool]:
    """:func:`_trial_stats` computed from the step log."""
    _check_columns(steps, STEP_COLUMNS, "step")
    _check_columns(episodes, EPISODE_COLUMNS, "episode")
    trials = episodes["trial"].to_numpy()
    if len(np.unique(trials)) != len(trials):
        raise ValueError("episode log: trial ids repeat (allowed: one row per trial)")
    row_of = pd.Index(trials).get_indexer(steps["trial"].to_numpy())
    if (row_of < 0).any():
        unknown = sorted(set(steps["trial"][row_of < 0].tolist()))[:5]
        raise ValueError(f"step log: trial(s) {unknown} have no row in the episode log")
    offset = steps["offset_m"].to_numpy(dtype=float)
    speed = steps["speed_kmh"].to_numpy(dtype=float)
    steering = steps["steering"].to_numpy(dtype=float)
    d_offset, d_steering = offset - offset.mean(), steering - steering.mean()
    # Logs written before the episode log held the lane width: every episode in the given one.
    widths_m = episodes["lane_width_m"].to_numpy(dtype=float)[row_of] if "lane_width_m" in episodes else lane_width_m
    per_step = {
        "count": np.ones_like(offset),
        "offset2": offset**2,
        "offset2_in_lanes": offset**2 * (lane_width_m / widths_m) ** 2,
        "abs_offset": np.abs(offset),
        "doffset": d_offset,
        "doffset2": d_offset**2,
        "speed": speed,
        "dspeed2": (speed - target_speed_kmh) ** 2,
        "dsteering": d_steering,
        "dsteering2": d_steering**2,
        "offset": offset,
    }
    sums = np.zeros((len(trials), len(_SUMS)))
    for name, values in per_step.items():
        sums[:, _COL[name]] = np.bincount(row_of, weights=values, minlength=len(trials))
    for name in _LOGGED_EPISODE_SUMS:
        sums[:, _COL[name]] = episodes[name].to_numpy(dtype=float)
    sums[:, _COL["failed"]] = episodes["end_reason"].isin(FAILURES).to_numpy(dtype=float)
    max_abs = np.zeros(len(trials))
    np.maximum.at(max_abs, row_of, np.abs(offset))
    has_leader = all(c in steps.columns for c in LEADER_COLUMNS)
    _add_quality_sums(sums, steps, row_of, has_leader)
    return sums, max_abs, has_leader


def _add_per_trial(sums: np.ndarray, value: str, flag: str, per_trial: np.ndarray) -> None:
    """A per-trial value (NaN or inf where a trial has none) into its sums column, the trials that have one flagged."""
    has = np.isfinite(per_trial)
    sums[:, _COL[value]] = np.where(has, per_trial, 0.0)
    sums[:, _COL[flag]] = has


def _add_quality_sums(sums: np.ndarray, steps: pd.DataFrame, row_of: np.ndarray, has_leader: bool) -> None:
    """The driving-quality columns of ``sums`` (:mod:`lkbench.driving_quality`), from steps sorted by trial, time."""
    n_trials = len(sums)
    time_s = steps["t"].to_numpy(dtype=float)
    order = quality.trial_order(row_of, time_s)
    trial_row, time_s = row_of[order], time_s[order]
    steering = steps["steering"].to_numpy(dtype=float)[order]
    offset = steps["offset_m"].to_numpy(dtype=float)[order]
    rates = quality.derivative_squares(steering, time_s, trial_row, 1, n_trials)
    sums[:, _COL["steering_rate2"]], sums[:, _COL["steering_rates"]] = rates
    jerks = quality.derivative_squares(offset, time_s, trial_row, 3, n_trials)
    sums[:, _COL["lateral_jerk2"]], sums[:, _COL["lateral_jerks"]] = jerks
    step_s = quality.step_period_s(trial_row, time_s)
    smoothness = quality.caps_smoothness(steering, trial_row, n_trials, step_s)
    _add_per_trial(sums, "smoothness", "smoothness_trials", smoothness)
    if not has_leader:
        return
    followed = quality.following(
        steps["leader_gap_m"].to_numpy(dtype=float)[order],
        steps["leader_speed_mps"].to_numpy(dtype=float)[order],
        steps["speed_kmh"].to_numpy(dtype=float)[order] / 3.6,
        trial_row,
        n_trials,
    )
    _add_per_trial(sums, "min_headway", "headway_trials", followed.min_headway_s)
    sums[:, _COL["short_headway_steps"]] = followed.short_steps
    # The harmonic mean of the shortest TTCs: the closest calls weigh most, and a trial that closes in at
    # a few cm/s (a TTC of minutes) or never (inf, 0 here) does not swamp the mean.
    inverse_ttc = 1.0 / np.maximum(followed.min_ttc_s, _SHORTEST_TTC_S)
    sums[:, _COL["inverse_min_ttc"]] = np.where(followed.led, inverse_ttc, 0.0)
    sums[:, _COL["led_trials"]] = followed.led


def _metrics_from_totals(
    total: np.ndarray, max_abs_offset_m: np.ndarray, episodes: int | np.ndarray, lane_width_m: float
) -> dict[str, np.ndarray]:
    """Metrics (except episodes, steps) of groups of trials from their summed statistics.

    ``total`` is (..., len(_SUMS)) sums over a group of ``episodes`` trials (a number, or one per group),
    ``max_abs_offset_m`` (...,) the group's largest |offset|; a group without steps gets NaN step metrics.
    """
    t = {name: total[..., i] for name, i in _COL.items()}
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = {name: t[name] / t["count"] for name in _STEP_SUMS}
        quality_of = {
            "steering_rate_rms_radps": np.sqrt(t["steering_rate2"] / t["steering_rates"]),
            "steering_smoothness_rad": t["smoothness"] / t["smoothness_trials"],
            "lateral_jerk_rms_mps3": np.sqrt(t["lateral_jerk2"] / t["lateral_jerks"]),
            "headway_min_s": t["min_headway"] / t["headway_trials"],
            "headway_under_1s_share": t["short_headway_steps"] / t["count"],
            "ttc_min_s": t["led_trials"] / t["inverse_min_ttc"],
        }
    rmse = np.sqrt(mean["offset2"])
    return {
        "rmse_m": rmse,
        "std_m": np.sqrt(np.maximum(mean["doffset2"] - mean["doffset"] ** 2, 0.0)),
        "nrmse": np.sqrt(mean["offset2_in_lanes"]) / lane_width_m,
        "mean_abs_offset_m": mean["abs_offset"],
        "max_abs_offset_m": max_abs_offset_m,
        "departure_rate": t["departed"] / episodes,
        "collision_rate": t["collided"] / episodes,
        "failure_rate": t["failed"] / episodes,
        "mean_speed_kmh": mean["speed"],
        "speed_rmse_kmh": np.sqrt(mean["dspeed2"]),
        "steering_std": np.sqrt(np.maximum(mean["dsteering2"] - mean["dsteering"] ** 2, 0.0)),
        "completion": t["completion"] / episodes,
        **quality_of,
    }


def _shown(values: dict[str, np.ndarray], has_leader: bool) -> dict[str, np.ndarray]:
    """``values`` without the leader metrics where the log has no leader columns."""
    return {k: v for k, v in values.items() if has_leader or k not in LEADER_METRIC_KEYS}


def compute_metrics(
    steps: pd.DataFrame | None,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
) -> dict[str, float]:
    """The metrics as plain Python numbers, keyed and ordered as :data:`METRIC_KEYS`.

    ``steps`` needs :data:`STEP_COLUMNS` (offset positive right, in metres; steering in radians),
    ``episodes`` one row per trial with :data:`EPISODE_COLUMNS`; where ``episodes`` carries the trial
    statistics (:func:`with_trial_statistics`) they are read instead and ``steps`` may be None. Offsets are
    pooled over all steps: ``rmse_m = sqrt(mean(offset^2))``, ``std_m`` the population std, ``nrmse = rmse_m /
    lane_width_m`` (where the episode log has ``lane_width_m``, each step's offset is divided by its
    episode's: a family's levels have widths of their own); ``speed_rmse_kmh`` is against
    ``target_speed_kmh``; rates and completion are means over episodes; ``steps`` counts step rows.

    Driving quality (:mod:`lkbench.driving_quality`): ``steering_rate_rms_radps`` and
    ``lateral_jerk_rms_mps3`` (the third time derivative of the offset) are RMS over all steps;
    ``steering_smoothness_rad`` (CAPS Sm) and ``headway_min_s`` are the mean over the trials that
    have one of each trial's value (its smoothness; its shortest headway); ``headway_under_1s_share``
    is the share of all steps under 1 s of headway; ``ttc_min_s`` the harmonic mean over the trials
    that had a leader of each trial's shortest time to collision while closing in (inf for a trial
    that never closed in; inf where none did). The last three need :data:`LEADER_COLUMNS` and are left
    out without them. A metric that no trial has a value for is NaN.

    Raises ValueError on missing columns, empty logs or steps of trials absent from ``episodes``.
    """
    sums, max_abs, has_leader = _trial_stats(steps, episodes, lane_width_m, target_speed_kmh)
    values = _metrics_from_totals(sums.sum(axis=0), max_abs.max(), len(sums), lane_width_m)
    result: dict[str, float] = {"episodes": len(episodes), "steps": int(sums[:, _COL["count"]].sum())}
    # NaN as the one math.nan, so that two equal results compare equal (as they do once through JSON).
    result.update({name: math.nan if np.isnan(v) else float(v) for name, v in _shown(values, has_leader).items()})
    return {key: result[key] for key in METRIC_KEYS if key in result}


def metrics_by_group(
    steps: pd.DataFrame | None,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
    groups: np.ndarray,
) -> dict[str, np.ndarray]:
    """The metrics of each group of trials, as :func:`compute_metrics` computes them over a group's trials alone.

    :param steps: the per-step log (:data:`STEP_COLUMNS`); None where ``episodes`` has the trial statistics.
    :param episodes: the per-episode log (:data:`EPISODE_COLUMNS`), one row per trial.
    :param lane_width_m: as for :func:`compute_metrics`.
    :param target_speed_kmh: as for :func:`compute_metrics`.
    :param groups: each episode row's group, integers 0 .. G - 1 (e.g. the codes of ``pandas.factorize``).
    :return: {name: (G,)}: ``episodes`` (trials per group), every metric but ``steps``, the leader
        metrics left out as in :func:`compute_metrics`, and ``mean_offset_m``, the mean signed offset (m,
        positive right: where in its lane the group drives); NaN for a group without trials.
    """
    sums, max_abs, has_leader = _trial_stats(steps, episodes, lane_width_m, target_speed_kmh)
    n_groups = int(groups.max()) + 1
    totals = np.zeros((n_groups, sums.shape[1]))
    np.add.at(totals, groups, sums)
    largest = np.full(n_groups, np.nan)
    np.fmax.at(largest, groups, max_abs)
    trials = np.bincount(groups, minlength=n_groups)
    with np.errstate(divide="ignore", invalid="ignore"):  # a group without trials: NaN
        values = _metrics_from_totals(totals, largest, trials, lane_width_m)
        mean_offset_m = totals[:, _COL["offset"]] / totals[:, _COL["count"]]
    return {"episodes": trials, **_shown(values, has_leader), "mean_offset_m": mean_offset_m}


def bootstrap_draws(
    steps: pd.DataFrame | None,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """``n_boot`` bootstrap replicates of every metric but ``episodes`` and ``steps``: {name: (n_boot,)}
    (the leader metrics left out as in :func:`compute_metrics`).

    Whole trials are resampled with replacement (steps within an episode are correlated, so
    resampling steps would make the intervals far too narrow). ``seed`` fixes the resampling. A
    resample made only of zero-step trials has NaN step metrics. ``lkbench compare`` resamples
    these replicates again across seeds.
    """
    if n_boot < 1:
        raise ValueError(f"n_boot: {n_boot!r} is out of range (allowed: >= 1)")
    sums, max_abs, has_leader = _trial_stats(steps, episodes, lane_width_m, target_speed_kmh)
    n_trials = len(sums)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_trials, size=(n_boot, n_trials))
    # How often each resample drew each trial: (n_boot, n_trials); sums are then one matrix product.
    times = np.bincount((picks + n_trials * np.arange(n_boot)[:, None]).ravel(), minlength=n_boot * n_trials)
    times = times.reshape(n_boot, n_trials).astype(float)
    drawn_max = np.where(times > 0, max_abs, 0.0).max(axis=1)
    return _shown(_metrics_from_totals(times @ sums, drawn_max, n_trials, lane_width_m), has_leader)


def percentile_interval(draws: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap replicates, NaN replicates left out (NaN when all
    are); infinite replicates (a time to collision where no drawn trial closed in) sort above all others."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: {level!r} is out of range (allowed: 0 < level < 1)")
    if np.isnan(draws).all():  # a metric that no trial has a value for (no leader ever within range)
        return math.nan, math.nan
    tail = (1.0 - level) / 2 * 100
    with np.errstate(invalid="ignore"):
        low, high = np.nanpercentile(draws, [tail, 100 - tail])
    if np.isposinf(draws).any():  # between two infinite replicates (no trial closed in) inf - inf is NaN
        low, high = (math.inf if math.isnan(bound) else bound for bound in (low, high))
    return float(low), float(high)


def side_of_zero(low: float, high: float) -> int:
    """Where an interval lies: 1 wholly above 0, -1 wholly below, 0 where it holds 0 (or is NaN): the one rule
    by which a difference is told apart from none."""
    return 1 if low > 0 else -1 if high < 0 else 0


def bootstrap_ci(
    steps: pd.DataFrame | None,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, tuple[float, float]]:
    """Percentile bootstrap intervals (over trials, see :func:`bootstrap_draws`) for every metric
    but ``episodes`` and ``steps``; ``level`` is the central coverage, e.g. 0.95 for [2.5 %, 97.5 %]
    (:func:`percentile_interval` checks it)."""
    draws = bootstrap_draws(steps, episodes, lane_width_m, target_speed_kmh, n_boot, seed)
    return {name: percentile_interval(values, level) for name, values in draws.items()}
