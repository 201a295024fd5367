"""The comparison figures of ``lkbench compare`` as PNG files (matplotlib, no display needed).

Training curves smooth each seed's episodes over the last few and draw the mean over seeds with
the range of the seeds as a band; evaluation figures draw the seed-aggregated metrics
with their 95 % intervals.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from lkbench.aggregate import Aggregate  # noqa: E402
from lkbench.atomic import write_with  # noqa: E402
from lkbench.levels import evaluated_on_label  # noqa: E402
from lkbench.run_folder import TRAIN_LOG_TERMS  # noqa: E402
from lkbench.termination import FAILURES  # noqa: E402

__all__ = [
    "CURVE_PANELS",
    "smoothed_curve",
    "training_curves",
    "reward_term_curves",
    "steering_boxes",
    "safety_bars",
    "driving_quality",
    "DRIVING_QUALITY_PANELS",
    "generalisation_heatmap",
    "sample_efficiency",
    "save_figure",
]

CURVE_PANELS = {
    "mean_abs_offset_m": "lateral deviation: mean |offset| (m)",
    "return": "episode return",
    "mean_speed_kmh": "mean speed (km/h)",
}
"""train.csv column -> y label of the training-curve panels (the paper's comparison figure)."""
CURVE_POINTS = 60
_CURVE_COLUMNS = 3  # panels in a row of a training-curve figure
SMOOTH_EPISODES = 5


def save_figure(fig, path: Path) -> None:
    """Lay ``fig`` out (unless it was made with a layout of its own), write it to ``path`` as a PNG
    (atomically) and close it."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    write_with(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def smoothed_curve(log: pd.DataFrame, column: str, grid: np.ndarray, window: int = SMOOTH_EPISODES) -> np.ndarray:
    """``column`` of a train log smoothed over ``window`` episodes, read at the timesteps ``grid``.

    The rolling mean of the last ``window`` episodes is interpolated between episode ends; before
    the first and after the last episode end the curve is NaN (nothing was measured there).
    """
    if log.empty:
        return np.full(len(grid), np.nan)
    timesteps = log["timestep"].to_numpy(dtype=float)
    smoothed = log[column].astype(float).rolling(window, min_periods=1).mean().to_numpy()
    values = np.interp(grid, timesteps, smoothed)
    return np.where((grid >= timesteps[0]) & (grid <= timesteps[-1]), values, np.nan)


def training_curves(logs: dict[str, list[pd.DataFrame]], total_steps: int, path: Path, title: str) -> None:
    """Three panels (deviation, return, speed) against timesteps; a line per method, a band over its seeds.

    Each seed's episodes are smoothed over :data:`SMOOTH_EPISODES` episodes (:func:`smoothed_curve`).
    """
    _curve_panels(logs, CURVE_PANELS, total_steps, path, title)


def reward_term_curves(logs: dict[str, list[pd.DataFrame]], total_steps: int, path: Path, title: str) -> None:
    """What the learners were paid for during training: a panel per reward term (its per-step mean over each
    episode, unweighted, from ``train.csv``; the headway term only where a method's reward has it) and the share of
    episodes that ended in a failure, against timesteps; a line per method, a band over its seeds.

    :param logs: per method, its seeds' training logs, each with the end reason and the terms (an lkbench's since
        they were logged); rows without them (an older part of a resumed run) are left out.
    """
    failures = {str(reason) for reason in FAILURES}

    def with_failures(log: pd.DataFrame) -> pd.DataFrame:
        return log.dropna(subset=["end_reason"]).assign(failed=lambda d: d.end_reason.isin(failures))

    shown = {method: [with_failures(log) for log in seeds] for method, seeds in logs.items()}
    panels = {f"mean_{term}_term": f"{term} term (per-step mean, unweighted)" for term in TRAIN_LOG_TERMS}
    if all(log["mean_headway_term"].isna().all() for seeds in shown.values() for log in seeds):
        del panels["mean_headway_term"]
    _curve_panels(shown, {**panels, "failed": "share of episodes ending in a failure"}, total_steps, path, title)


def _curve_panels(
    logs: dict[str, list[pd.DataFrame]], panels: dict[str, str], total_steps: int, path: Path, title: str
) -> None:
    """A panel per train-log column of ``panels`` (column -> y label) against timesteps; a line per method (the
    mean over its seeds of each seed's :func:`smoothed_curve`), a band over its seeds (their range)."""
    columns = min(len(panels), _CURVE_COLUMNS)
    rows = -(-len(panels) // columns)
    fig, grid = plt.subplots(rows, columns, figsize=(5.2 * columns, 4.2 * rows), squeeze=False)
    axes = grid.ravel()
    for ax in axes[len(panels) :]:
        ax.axis("off")
    x = np.linspace(0, total_steps, CURVE_POINTS)
    for method, seed_logs in logs.items():
        for ax, column in zip(axes, panels):
            curves = np.stack([smoothed_curve(log, column, x) for log in seed_logs])
            with warnings.catch_warnings():  # timesteps before any seed's first episode end are NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, low, high = np.nanmean(curves, 0), np.nanmin(curves, 0), np.nanmax(curves, 0)
            (line,) = ax.plot(x, mean, label=f"{method} ({len(seed_logs)} seed{'s' * (len(seed_logs) > 1)})")
            if len(seed_logs) > 1:
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    for ax, label in zip(axes, panels.values()):
        ax.set_xlabel(f"training timesteps (mean of the last {SMOOTH_EPISODES} episodes)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, title="band: range over seeds", title_fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def steering_boxes(steering_deg: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Box plot of the evaluation steering angle per method (whiskers 5-95 %, outliers not drawn)."""
    fig, ax = plt.subplots(figsize=(1.3 * len(steering_deg) + 3, 4.5))
    ax.boxplot(list(steering_deg.values()), whis=(5, 95), showfliers=False)
    ax.set_xticks(range(1, len(steering_deg) + 1), list(steering_deg), rotation=20, ha="right")
    ax.axhline(0.0, color="grey", linewidth=0.8, linestyle="--")
    ax.set_ylabel("steering angle (deg)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(f"{title}\nbox 25-75 %, line median, whiskers 5-95 %", fontsize=10)
    save_figure(fig, path)


def safety_bars(aggregates: list[Aggregate], path: Path, title: str) -> None:
    """Grouped bars per method: collision, departure and failure rates, completion, with 95 % intervals."""
    keys = {
        "collision_rate": "collision rate",
        "departure_rate": "departure rate",
        "failure_rate": "failure rate (any failure end)",
        "completion": "completion",
    }
    methods = [a.group.method for a in aggregates]
    width = 0.8 / len(keys)
    # Constrained: the legend beside the axes and the title both inside the figure (with two methods the title
    # was cut off).
    fig, ax = plt.subplots(figsize=(max(1.2 * len(methods) + 4, 8.0), 4.5), layout="constrained")
    for i, (key, label) in enumerate(keys.items()):
        mean = np.array([a.mean[key] for a in aggregates])
        low = np.array([a.ci95[key][0] for a in aggregates])
        high = np.array([a.ci95[key][1] for a in aggregates])
        x = np.arange(len(methods)) + (i - (len(keys) - 1) / 2) * width
        ax.bar(x, mean, width, label=label)
        ax.errorbar(
            x,
            mean,
            yerr=[np.maximum(mean - low, 0), np.maximum(high - mean, 0)],
            fmt="none",
            ecolor="black",
            capsize=3,
            linewidth=1,
        )
    ax.set_xticks(range(len(methods)), methods, rotation=20, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction of evaluation trials")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title)
    save_figure(fig, path)


DRIVING_QUALITY_PANELS = {
    "steering_rate_rms_radps": ("steering rate, RMS", "rad/s"),
    "steering_smoothness_rad": ("steering smoothness, CAPS Sm", "rad"),
    "lateral_jerk_rms_mps3": ("lateral jerk, RMS", "m/s$^3$"),
    "headway_min_s": ("shortest time headway\n(mean over trials with a leader)", "s"),
    "headway_under_1s_share": ("share of the time under 1 s headway", "fraction of the steps"),
    "ttc_min_s": ("shortest time to collision\n(harmonic mean over trials with a leader)", "s"),
}
"""The driving-quality figure's panels, metric key -> (title, unit): the first row smoothness (log
scale: a weaving learner's are orders of magnitude above pid's), the second the following of the car ahead."""


def driving_quality(aggregates: list[Aggregate], path: Path, title: str, reference: str = "pid") -> None:
    """Bars per method with 95 % intervals for each of :data:`DRIVING_QUALITY_PANELS`, every value written
    above its bar; ``reference`` (the classical controller) grey, its value a dashed line across the panel.
    A method whose logs cannot give a metric (written before the leader was logged) is marked ``not logged``,
    one whose trials never had a finite value (no leader in range, never closing in) ``none``; a panel
    that no method has a value for says why instead."""
    methods = [a.group.method for a in aggregates]
    columns = len(DRIVING_QUALITY_PANELS) // 2
    # At least 12.5 in wide: with two or three methods the title and the panels' two-line titles were cut off.
    fig, axes = plt.subplots(2, columns, figsize=(max(columns * (0.62 * len(methods) + 1.8), 12.5), 8.6))
    x = np.arange(len(methods))
    for ax, (key, (label, unit)) in zip(axes.ravel(), DRIVING_QUALITY_PANELS.items()):
        smoothness = key in list(DRIVING_QUALITY_PANELS)[:columns]
        mean = np.array([a.mean.get(key, np.nan) for a in aggregates])
        low, high = (np.array([a.ci95.get(key, (np.nan, np.nan))[i] for a in aggregates]) for i in (0, 1))
        shown = np.isfinite(mean)
        ax.set_xticks(x, methods, rotation=25, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(methods) - 0.4)
        ax.set_title(label, fontsize=10)
        if not shown.any():
            logged = any(key in a.mean for a in aggregates)
            ax.text(
                0.5,
                0.5,
                "no trial had a value" if logged else "not in these logs:\nevaluated before the leader was logged",
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="0.3",
            )
            ax.set_yticks([])
            continue
        colours = ["0.6" if m == reference else ("C0" if smoothness else "C1") for m in methods]
        ax.bar(x[shown], mean[shown], 0.7, color=[c for c, s in zip(colours, shown) if s])
        # An interval open upwards (a shortest TTC whose replicates drew trials that never closed in) leaves the
        # panel's scale to the finite values and reaches its top.
        open_upwards = np.isinf(high)
        top = np.fmax(np.where(open_upwards, np.nan, high), mean)  # where a value's label goes: above its interval
        # TTC on a log scale too: a seed that hardly closes in has a TTC of hours beside others' seconds.
        log = (smoothness or key == "ttc_min_s") and (mean[shown] > 0).all()
        if log:
            ax.set_yscale("log")
            ax.set_ylim(mean[shown].min() / 3, np.nanmax(top) * 8)
        else:
            ax.set_ylim(0, np.nanmax(top) * 1.25 if np.nanmax(top) > 0 else 1.0)
        high = np.where(open_upwards, ax.get_ylim()[1], high)
        ax.errorbar(
            x[shown],
            mean[shown],
            yerr=[np.maximum(mean - low, 0)[shown], np.maximum(high - mean, 0)[shown]],
            fmt="none",
            ecolor="black",
            capsize=3,
            linewidth=1,
        )
        for i, a in enumerate(aggregates):
            if shown[i]:
                at = top[i] * 1.15 if log else top[i] + 0.02 * ax.get_ylim()[1]
                ax.text(i, at, f"{mean[i]:.3g}", ha="center", va="bottom", fontsize=7)
            else:
                text = "not logged" if key not in a.mean else "none"
                ax.text(
                    i,
                    0.02,
                    text,
                    ha="center",
                    va="bottom",
                    fontsize=8,
                    rotation=90,
                    color="0.3",
                    transform=ax.get_xaxis_transform(),
                )
        if reference in methods and shown[methods.index(reference)]:
            ax.axhline(mean[methods.index(reference)], color="0.4", linestyle="--", linewidth=0.8)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(
        f"{title}\nlower is smoother (top, log scale); shorter headway and TTC (log scale) follow closer (bottom); "
        f"{reference} grey and dashed; 95 % intervals"
    )
    save_figure(fig, path)


def generalisation_heatmap(
    frame: pd.DataFrame, methods: list[str], scenarios: list[str], trained_on: str, path: Path, title: str
) -> None:
    """Heat maps of RMSE, departure and failure rates: a row per method, a column per evaluation scenario (the
    one ``trained_on`` marked so), annotated."""
    panels = {
        "rmse_m": ("RMSE (m)", "{:.3f}"),
        "departure_rate": ("departure rate", "{:.2f}"),
        "failure_rate": ("failure rate", "{:.2f}"),
    }
    rates = ("departure_rate", "failure_rate")
    # One panel above the other: side by side, six scenarios made a strip too wide to read at a page's width.
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(1.6 * len(scenarios) + 3.5, len(panels) * (0.5 * len(methods) + 2.4)),
        layout="constrained",  # room for the figure's title above the first panel's
    )
    for ax, (key, (label, fmt)) in zip(axes, panels.items()):
        values = np.full((len(methods), len(scenarios)), np.nan)
        for r in frame.itertuples():
            values[methods.index(r.method), scenarios.index(r.scenario)] = getattr(r, key)
        image = ax.imshow(
            values,
            cmap="viridis_r",
            aspect="auto",
            vmin=0 if key in rates else None,
            vmax=1 if key in rates else None,
        )
        for (i, j), v in np.ndenumerate(values):
            ax.text(
                j,
                i,
                "not run" if np.isnan(v) else fmt.format(v),
                ha="center",
                va="center",
                fontsize=8,
                color="white" if not np.isnan(v) and image.norm(v) > 0.5 else "black",
            )
        ax.set_xticks(range(len(scenarios)), [])
        ax.set_yticks(range(len(methods)), methods)
        ax.set_title(label)
        fig.colorbar(image, ax=ax, shrink=0.8)
    trials = [int(frame[frame.scenario == s].trials.max()) for s in scenarios]
    labels = [f"{evaluated_on_label(s, trained_on, scenarios)}\n({n} trials)" for s, n in zip(scenarios, trials)]
    axes[-1].set_xticks(range(len(scenarios)), labels, rotation=20, ha="right")  # the panels share the columns
    axes[-1].set_xlabel("evaluated on")
    fig.suptitle(title)
    save_figure(fig, path)


def sample_efficiency(frame: pd.DataFrame, path: Path, title: str) -> None:
    """RMSE, departure rate and completion against training steps: a line per method (mean over seeds), a
    band for its 95 % interval over seeds; ``frame`` as :func:`lkbench.tables.sample_efficiency_frame` makes it."""
    panels = {"rmse_m": "lateral RMSE (m)", "departure_rate": "departure rate", "completion": "completion"}
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2))
    for method, rows in frame.groupby("method", sort=False):
        seeds = int(rows.seeds.max())
        for ax, key in zip(axes, panels):
            label = f"{method} ({seeds} seed{'s' * (seeds > 1)})"
            (line,) = ax.plot(rows.steps_trained, rows[key], marker="o", markersize=3, label=label)
            ax.fill_between(
                rows.steps_trained, rows[f"{key}_low"], rows[f"{key}_high"], color=line.get_color(), alpha=0.2, lw=0
            )
    for ax, label in zip(axes, panels.values()):
        ax.set_xlabel("training steps")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    trials = int(frame.trials.max())
    axes[0].legend(fontsize=8, title=f"deterministic policy, {trials} trials; band: 95 % over seeds", title_fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)
