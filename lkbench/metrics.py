"""The evaluation metrics from per-step and per-episode logs, with bootstrap intervals.

Step quantities (offsets, speeds, steering) are pooled over every step of every trial; rates and
completion are per episode. ``failure_rate`` counts every trial that ended in a failure
(:data:`lkbench.termination.FAILURES`): beside departures and collisions, a LiDAR-proximity end
(closing on the car ahead) and a stall, which the two narrower rates do not show. Both the point
estimates and the bootstrap go through the same per-trial sufficient statistics (counts, sums, sums
of squares, maxima), so a bootstrap resample of whole trials is a row of draw counts, and the sums
of all resamples are one matrix product.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from lkbench.termination import FAILURES

__all__ = [
    "METRIC_KEYS",
    "ADDED_METRIC_KEYS",
    "STEP_COLUMNS",
    "EPISODE_COLUMNS",
    "compute_metrics",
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
)
"""The metric names (of every ``--json`` output and ``eval.json``), in their order."""
ADDED_METRIC_KEYS = ("failure_rate",)
"""Metric names that an ``eval.json`` written by an older lkbench lacks; its logs hold what they need."""

STEP_COLUMNS = ("trial", "t", "offset_m", "speed_kmh", "steering", "reward", "lidar_min_m")
"""Columns a per-step log must have (``caption`` is optional); ``steering`` is in radians."""
EPISODE_COLUMNS = ("trial", "departed", "collided", "completion", "steps", "end_reason")
"""Columns a per-episode log must have; ``completion`` is the fraction of route or time achieved,
``end_reason`` a :class:`lkbench.termination.EndReason` value."""

# Per-trial sums, one column each: step sums then episode flags. Offsets and steering are also
# summed shifted by their pooled mean (d*), so that the standard deviations avoid cancellation.
_STEP_SUMS = ("count", "offset2", "abs_offset", "doffset", "doffset2", "speed", "dspeed2", "dsteering", "dsteering2")
_LOGGED_EPISODE_SUMS = ("departed", "collided", "completion")  # read as logged; "failed" from end_reason
_EPISODE_SUMS = (*_LOGGED_EPISODE_SUMS, "failed")
_SUMS = _STEP_SUMS + _EPISODE_SUMS
_COL = {name: i for i, name in enumerate(_SUMS)}


def _check_columns(frame: pd.DataFrame, required: tuple[str, ...], what: str) -> None:
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise ValueError(
            f"{what} log: missing column(s) {', '.join(missing)} (required: {', '.join(required)}; "
            f"found: {', '.join(map(str, frame.columns)) or 'none'})"
        )
    if frame.empty:
        raise ValueError(f"{what} log: no rows (need at least one {what})")


def _trial_stats(steps: pd.DataFrame, episodes: pd.DataFrame, target_speed_kmh: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-trial sums (n_trials, len(_SUMS)) and largest |offset| (n_trials,), in the episodes' order."""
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
    per_step = {
        "count": np.ones_like(offset),
        "offset2": offset**2,
        "abs_offset": np.abs(offset),
        "doffset": d_offset,
        "doffset2": d_offset**2,
        "speed": speed,
        "dspeed2": (speed - target_speed_kmh) ** 2,
        "dsteering": d_steering,
        "dsteering2": d_steering**2,
    }
    sums = np.zeros((len(trials), len(_SUMS)))
    for name, values in per_step.items():
        sums[:, _COL[name]] = np.bincount(row_of, weights=values, minlength=len(trials))
    for name in _LOGGED_EPISODE_SUMS:
        sums[:, _COL[name]] = episodes[name].to_numpy(dtype=float)
    sums[:, _COL["failed"]] = episodes["end_reason"].isin(FAILURES).to_numpy(dtype=float)
    max_abs = np.zeros(len(trials))
    np.maximum.at(max_abs, row_of, np.abs(offset))
    return sums, max_abs


def _metrics_from_totals(
    total: np.ndarray, max_abs_offset_m: np.ndarray, episodes: int, lane_width_m: float
) -> dict[str, np.ndarray]:
    """Metrics (except episodes, steps) of groups of trials from their summed statistics.

    ``total`` is (..., len(_SUMS)) sums over a group of ``episodes`` trials, ``max_abs_offset_m``
    (...,) the group's largest |offset|; a group without steps gets NaN step metrics.
    """
    t = {name: total[..., i] for name, i in _COL.items()}
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = {name: t[name] / t["count"] for name in _STEP_SUMS}
    rmse = np.sqrt(mean["offset2"])
    return {
        "rmse_m": rmse,
        "std_m": np.sqrt(np.maximum(mean["doffset2"] - mean["doffset"] ** 2, 0.0)),
        "nrmse": rmse / lane_width_m,
        "mean_abs_offset_m": mean["abs_offset"],
        "max_abs_offset_m": max_abs_offset_m,
        "departure_rate": t["departed"] / episodes,
        "collision_rate": t["collided"] / episodes,
        "failure_rate": t["failed"] / episodes,
        "mean_speed_kmh": mean["speed"],
        "speed_rmse_kmh": np.sqrt(mean["dspeed2"]),
        "steering_std": np.sqrt(np.maximum(mean["dsteering2"] - mean["dsteering"] ** 2, 0.0)),
        "completion": t["completion"] / episodes,
    }


def compute_metrics(
    steps: pd.DataFrame,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
) -> dict[str, float]:
    """The metrics as plain Python numbers, keyed and ordered as :data:`METRIC_KEYS`.

    ``steps`` needs :data:`STEP_COLUMNS` (offset positive right, in metres; steering in radians),
    ``episodes`` one row per trial with :data:`EPISODE_COLUMNS`. Offsets are pooled over all
    steps: ``rmse_m = sqrt(mean(offset^2))``, ``std_m`` the population std, ``nrmse = rmse_m /
    lane_width_m``; ``speed_rmse_kmh`` is against ``target_speed_kmh``; rates and completion are
    means over episodes; ``steps`` counts step rows. Raises ValueError on missing columns, empty
    logs or steps of trials absent from ``episodes``.
    """
    sums, max_abs = _trial_stats(steps, episodes, target_speed_kmh)
    values = _metrics_from_totals(sums.sum(axis=0), max_abs.max(), len(sums), lane_width_m)
    result: dict[str, float] = {"episodes": len(episodes), "steps": len(steps)}
    result.update({name: float(value) for name, value in values.items()})
    return {key: result[key] for key in METRIC_KEYS}


def bootstrap_draws(
    steps: pd.DataFrame,
    episodes: pd.DataFrame,
    lane_width_m: float,
    target_speed_kmh: float,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """``n_boot`` bootstrap replicates of every metric but ``episodes`` and ``steps``: {name: (n_boot,)}.

    Whole trials are resampled with replacement (steps within an episode are correlated, so
    resampling steps would make the intervals far too narrow). ``seed`` fixes the resampling. A
    resample made only of zero-step trials has NaN step metrics. ``lkbench compare`` resamples
    these replicates again across seeds.
    """
    if n_boot < 1:
        raise ValueError(f"n_boot: {n_boot!r} is out of range (allowed: >= 1)")
    sums, max_abs = _trial_stats(steps, episodes, target_speed_kmh)
    n_trials = len(sums)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_trials, size=(n_boot, n_trials))
    # How often each resample drew each trial: (n_boot, n_trials); sums are then one matrix product.
    times = np.bincount((picks + n_trials * np.arange(n_boot)[:, None]).ravel(), minlength=n_boot * n_trials)
    times = times.reshape(n_boot, n_trials).astype(float)
    drawn_max = np.where(times > 0, max_abs, 0.0).max(axis=1)
    return _metrics_from_totals(times @ sums, drawn_max, n_trials, lane_width_m)


def percentile_interval(draws: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap replicates, NaN replicates left out."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: {level!r} is out of range (allowed: 0 < level < 1)")
    tail = (1.0 - level) / 2 * 100
    low, high = np.nanpercentile(draws, [tail, 100 - tail])
    return float(low), float(high)


def bootstrap_ci(
    steps: pd.DataFrame,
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
