"""The generalisation protocol on a scenario family (``lkbench compare``): training levels against test levels.

A run trained on a family is evaluated on its test levels (trial i is test level i, which no training
draws) and, with ``lkbench eval DIR --levels training``, on the levels it trained on. From those:

- the **gap** (:func:`gap_frame`): per method and training-level count, its metrics on the training and on
  the test levels (mean over seeds with the 95 % interval of :func:`~lkbench.aggregate.aggregate`) and the
  gap, test minus training, with a 95 % interval from the same two-level bootstrap drawing the same seeds
  for both evaluations, which are of the same runs (:func:`~lkbench.aggregate.paired_difference`);
- the **conditions** (:func:`conditions_frame`): the test levels broken down by lighting x weather x marking
  wear (in :data:`WEAR_BINS`) from the episode logs' per-trial columns, RMSE and failure rate per cell;
- their figures: test RMSE and failure rate against the number of training levels
  (:func:`training_levels_figure`), and the failure rate per condition cell (:func:`conditions_heatmap`);
- **the family against one scenario** (:func:`family_against_one_frame`): a method trained on the family and the
  same method trained on one scenario, driven on the same scenarios, side by side with the difference and its
  interval (what training on the distribution changes on the scenarios both were driven on).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import get_args

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lkbench.aggregate import N_BOOT, Aggregate, Evaluation, PairedDifference, paired_difference
from lkbench.levels import test_levels_label
from lkbench.metrics import metrics_by_group
from lkbench.plots import save_figure
from lkbench.scenario import Lighting, Weather
from lkbench.tables import (
    TABLE_METRICS,
    against_cells,
    against_columns,
    interval_cell,
    markdown_table,
    put_against,
    signed,
)

__all__ = [
    "GAP_METRICS",
    "GAP_INTERVAL",
    "EVERY_LEVEL",
    "WEAR_EDGES",
    "WEAR_BINS",
    "CONDITION_COLUMNS",
    "on_test_levels",
    "gap_frame",
    "gap_markdown",
    "conditions_frame",
    "conditions_markdown",
    "training_levels_figure",
    "conditions_heatmap",
    "AGAINST_ONE_METRICS",
    "AGAINST_ONE_INTERVAL",
    "families",
    "family_against_one_frame",
    "family_against_one_markdown",
]

GAP_METRICS = {key: TABLE_METRICS[key] for key in ("rmse_m", "departure_rate", "failure_rate")}
"""The metrics of the gap table: key -> (heading, number format)."""
GAP_INTERVAL = (
    f"mean over seeds [95 % interval]; the gap is test minus training levels, its interval a two-level bootstrap "
    f"({N_BOOT} resamples) over the seeds, drawn alike for a run's two evaluations, and within each drawn seed "
    "over each evaluation's trials"
)
"""What the gap table's values and intervals are (its caption)."""
EVERY_LEVEL = "all"
"""The training-level count of a run that trained on every training level (a new one each episode)."""
WEAR_EDGES = (0.25, 0.5)
"""Marking wear (the share of the paint worn off) is binned below 0.25, from 0.25 below 0.5, from 0.5 on."""
WEAR_BINS = ("< 0.25", "0.25-0.5", ">= 0.5")
"""The marking-wear bins' names, in the order of :data:`WEAR_EDGES`."""
CONDITION_COLUMNS = ("lighting", "weather", "marking_wear")
"""The episode log's per-trial columns the test levels are broken down by (logs written before them lack them)."""
AGAINST_ONE_METRICS = {key: TABLE_METRICS[key] for key in ("rmse_m", "failure_rate")}
"""The metrics of the family-against-one-scenario table: key -> (heading, number format)."""
AGAINST_ONE_INTERVAL = (
    f"mean over seeds [95 % interval]; the difference is trained on the family minus trained on the one scenario, "
    f"its interval the percentile interval of the differences of the two groups' two-level bootstrap replicates "
    f"({N_BOOT} each; the two are different runs, so drawn apart); *better* or *worse* (for training on the "
    "family) where the interval is below or above 0, *not separated* where it holds 0"
)
"""What the family-against-one-scenario table's values, intervals and verdicts are (its caption)."""
_CELL = list(CONDITION_COLUMNS)
_CONDITION_METRICS = {"rmse_m": TABLE_METRICS["rmse_m"], "failure_rate": TABLE_METRICS["failure_rate"]}


def _level_count(evaluation: Evaluation) -> str:
    return EVERY_LEVEL if evaluation.train_levels is None else str(evaluation.train_levels)


def _count_order(count: str) -> float:
    """A training-level count as a number to sort by, :data:`EVERY_LEVEL` after every count."""
    return math.inf if count == EVERY_LEVEL else float(count)


def on_test_levels(aggregates: list[Aggregate]) -> list[Aggregate]:
    """The aggregates of evaluations on a scenario family's test levels, each method's counts of training
    levels together (in the order its first one comes), fewest first."""
    tests = [a for a in aggregates if a.group.first.levels == "test"]
    methods = {m: i for i, m in enumerate(dict.fromkeys(a.group.first.base_method for a in tests))}

    def order(agg: Aggregate) -> tuple[int, float]:
        return methods[agg.group.first.base_method], _count_order(_level_count(agg.group.first))

    return sorted(tests, key=order)


def _put(row: dict, name: str, of: Aggregate | PairedDifference | None, key: str) -> None:
    """``of``'s ``key`` and its interval into ``row`` as ``name``, ``name_low``, ``name_high`` (NaN without ``of``)."""
    row[name] = math.nan if of is None else of.mean[key]
    row[f"{name}_low"], row[f"{name}_high"] = (math.nan, math.nan) if of is None else of.ci95[key]


def gap_frame(aggregates: list[Aggregate]) -> pd.DataFrame:
    """One row per method evaluated on a family's test levels: :data:`GAP_METRICS` on its training levels
    (NaN where it was not evaluated there), on the test levels and their gap, each with its 95 % interval.

    :param aggregates: the aggregates of one training scenario, its training-levels evaluations among them.
    :return: columns method, base_method, train_levels (a count, or :data:`EVERY_LEVEL`), seeds (on the test
        levels), gap_seeds (on both), trials_training, trials_test, and per metric ``KEY_training``,
        ``KEY_test``, ``KEY_gap``, each with ``_low`` and ``_high``; in the order of :func:`on_test_levels`.
    """
    trained = {a.group.method: a for a in aggregates if a.group.first.levels == "training"}
    rows = []
    for test in on_test_levels(aggregates):
        first, training = test.group.first, trained.get(test.group.method)
        gap = paired_difference(test, training, GAP_METRICS) if training is not None else None
        row = {
            "method": test.group.method,
            "base_method": first.base_method,
            "train_levels": _level_count(first),
            "seeds": len(test.group.evaluations),
            "gap_seeds": 0 if gap is None else len(gap.seeds),
            "trials_training": math.nan if training is None else training.group.first.trials,
            "trials_test": first.trials,
        }
        for key in GAP_METRICS:
            for part, of in (("training", training), ("test", test), ("gap", gap)):
                _put(row, f"{key}_{part}", of, key)
        rows.append(row)
    return pd.DataFrame(rows)


def gap_markdown(frame: pd.DataFrame) -> str:
    """The gap table as Markdown: per metric its training, test and gap cells ``mean [low, high]``, ``-``
    where a method was not evaluated on its training levels."""
    header = ["Method", "Training levels", "Seeds", "Trials (training / test)"]
    header += [f"{heading}, {part}" for heading, _ in GAP_METRICS.values() for part in ("training", "test", "gap")]
    rows = []
    for _, row in frame.iterrows():
        seeds, paired = int(row["seeds"]), int(row["gap_seeds"])
        training = "-" if pd.isna(row["trials_training"]) else str(int(row["trials_training"]))
        cells = [
            str(row["method"]),
            str(row["train_levels"]),
            str(seeds) if paired in (0, seeds) else f"{seeds} (gap: {paired} on both)",
            f"{training} / {int(row['trials_test'])}",
        ]
        for key, (_, fmt) in GAP_METRICS.items():
            cells += [interval_cell(row, f"{key}_training", fmt), interval_cell(row, f"{key}_test", fmt)]
            cells.append(interval_cell(row, f"{key}_gap", signed(fmt)))
        rows.append(cells)
    return markdown_table(header, rows)


def _wear_bins(wear: pd.Series) -> pd.Categorical:
    return pd.cut(wear, [-math.inf, *WEAR_EDGES, math.inf], right=False, labels=list(WEAR_BINS))


def _seed_cells(evaluation: Evaluation) -> pd.DataFrame | None:
    """One evaluation's trials per condition cell: trials, RMSE, failure rate; None where its log lacks the columns."""
    steps, episodes = evaluation.logs()
    if not set(CONDITION_COLUMNS) <= set(episodes.columns):
        return None
    cells = pd.DataFrame(
        {
            "lighting": pd.Categorical(episodes["lighting"], categories=get_args(Lighting)),
            "weather": pd.Categorical(episodes["weather"], categories=get_args(Weather)),
            "marking_wear": _wear_bins(episodes["marking_wear"]),
        }
    )
    grouped = cells.groupby(_CELL, observed=True)
    codes = grouped.ngroup().to_numpy()
    values = metrics_by_group(steps, episodes, evaluation.lane_width_m, evaluation.target_speed_kmh, codes)
    return (
        grouped.size()
        .index.to_frame(index=False)
        .assign(trials=values["episodes"], rmse_m=values["rmse_m"], failure_rate=values["failure_rate"])
    )


def conditions_frame(tests: list[Aggregate]) -> tuple[pd.DataFrame, list[str]]:
    """The test levels per condition cell (lighting, weather, marking-wear bin), per method: RMSE and failure
    rate, mean over seeds, and the trials in the cell (every seed drives the same test levels).

    :param tests: aggregates of evaluations on a family's test levels (:func:`on_test_levels`).
    :return: the frame (columns method, lighting, weather, marking_wear (a :data:`WEAR_BINS` name), seeds,
        trials, rmse_m, failure_rate; only the cells that hold a trial, in the conditions' order), and the
        methods left out because a seed's episode log lacks :data:`CONDITION_COLUMNS`.
    """
    frames, unlogged = [], []
    for agg in tests:
        per_seed = [_seed_cells(e) for e in agg.group.evaluations]
        if any(cells is None for cells in per_seed):
            unlogged.append(agg.group.method)
            continue
        cells = (
            pd.concat(per_seed)
            .groupby(_CELL, observed=True)
            .agg(
                seeds=("trials", "size"),
                trials=("trials", "first"),
                rmse_m=("rmse_m", "mean"),
                failure_rate=("failure_rate", "mean"),
            )
        )
        frames.append(cells.reset_index().assign(method=agg.group.method))
    columns = ["method", *_CELL, "seeds", "trials", *_CONDITION_METRICS]
    return (pd.concat(frames)[columns].reset_index(drop=True) if frames else pd.DataFrame(columns=columns)), unlogged


def conditions_markdown(frame: pd.DataFrame) -> str:
    """The condition cells as Markdown: a row per method and cell that holds a trial."""
    header = ["Method", "Lighting", "Weather", "Marking wear", "Seeds", "Trials"]
    header += [heading for heading, _ in _CONDITION_METRICS.values()]
    rows = [
        [str(r["method"]), str(r["lighting"]), str(r["weather"]), str(r["marking_wear"])]
        + [str(int(r["seeds"])), str(int(r["trials"]))]
        + [interval_cell(r, key, fmt) for key, (_, fmt) in _CONDITION_METRICS.items()]
        for _, r in frame.iterrows()
    ]
    return markdown_table(header, rows)


def training_levels_figure(frame: pd.DataFrame, path: Path, title: str) -> None:
    """Test RMSE and failure rate against the number of training levels (:data:`EVERY_LEVEL` at the right
    end): a line per method with its 95 % intervals, its training levels' values dashed where it was
    evaluated there; ``frame`` as :func:`gap_frame` makes it."""
    panels = {"rmse_m": "RMSE (m)", "failure_rate": "failure rate"}
    counts = sorted(set(frame["train_levels"]), key=_count_order)
    position = {count: i for i, count in enumerate(counts)}
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels) + 2.4, 4.4))
    methods = frame.groupby("base_method", sort=False)
    for i, (method, rows) in enumerate(methods):
        # Each method a little to the side, so that intervals at one count do not hide each other.
        x = rows["train_levels"].map(position).to_numpy() + 0.04 * (i - (len(methods) - 1) / 2)
        for ax, key in zip(axes, panels):
            test = rows[f"{key}_test"].to_numpy()
            below, above = test - rows[f"{key}_test_low"].to_numpy(), rows[f"{key}_test_high"].to_numpy() - test
            drawn = ax.errorbar(
                x, test, yerr=[np.maximum(below, 0), np.maximum(above, 0)], marker="o", capsize=3, label=method
            )
            ax.plot(x, rows[f"{key}_training"], linestyle="--", marker=".", color=drawn[0].get_color(), alpha=0.6)
    for ax, label in zip(axes, panels.values()):
        ax.set_xticks(range(len(counts)), counts)
        ax.set_xlim(-0.3, len(counts) - 0.7)
        ax.set_xlabel("training levels")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[-1].legend(
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        title="solid: test levels, 95 % interval\ndashed: its training levels",
        title_fontsize=8,
    )
    fig.suptitle(title)
    save_figure(fig, path)


def conditions_heatmap(frame: pd.DataFrame, path: Path, title: str) -> None:
    """A panel per method: the failure rate of each (lighting, weather) row and marking-wear column of the
    test levels as colour, with the rate, the RMSE and the trial count written in each cell; ``frame`` as
    :func:`conditions_frame` makes it."""
    methods = list(dict.fromkeys(frame["method"]))
    pairs = frame[["lighting", "weather"]].drop_duplicates().sort_values(["lighting", "weather"])
    row_of = {pair: i for i, pair in enumerate(pairs.itertuples(index=False, name=None))}
    columns = min(len(methods), 4)
    lines = math.ceil(len(methods) / columns)
    # Constrained layout: tight_layout would let the title run into the first panels and not place one colour bar
    # for them all.
    fig, axes = plt.subplots(
        lines,
        columns,
        figsize=(4.3 * columns, 0.55 * len(row_of) * lines + 1.4 * lines + 0.8),
        squeeze=False,
        layout="constrained",
    )
    for ax, method in zip(axes.ravel(), methods):
        rates = np.full((len(row_of), len(WEAR_BINS)), np.nan)
        for r in frame[frame["method"] == method].itertuples():
            i, j = row_of[(r.lighting, r.weather)], WEAR_BINS.index(r.marking_wear)
            rates[i, j] = r.failure_rate
            text = f"{r.failure_rate:.2f}\n{r.rmse_m:.2f} m, n={r.trials}"
            shade = "white" if r.failure_rate > 0.5 else "black"
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=shade)
        image = ax.imshow(rates, cmap="viridis_r", vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(WEAR_BINS)), WEAR_BINS, fontsize=8)
        ax.set_yticks(range(len(row_of)), [f"{lighting}, {weather}" for lighting, weather in row_of], fontsize=8)
        ax.set_xlabel("marking wear", fontsize=8)
        ax.set_title(method, fontsize=9)
    for ax in axes.ravel()[len(methods) :]:
        ax.axis("off")
    fig.colorbar(image, ax=axes, shrink=min(0.9, 3.0 / lines), label="failure rate")
    fig.suptitle(f"{title}\ncell: failure rate (colour), RMSE, test trials n; blank: no test level there")
    save_figure(fig, path)


def families(aggregates: list[Aggregate]) -> list[str]:
    """The training scenarios among ``aggregates`` that are scenario families: evaluated on their own test levels
    (a run trained on one scenario may be driven on a family's test levels too)."""
    tests = on_test_levels(aggregates)
    return list(dict.fromkeys(a.group.trained_on for a in tests if a.group.scenario == a.group.trained_on))


_AGAINST_ONE_SIDES = ("one", "family")
_AGAINST_ONE_COLUMNS = [
    "family", "one_scenario", "scenario", "method", "seeds_family", "seeds_one", "trials",
    *against_columns(AGAINST_ONE_METRICS, _AGAINST_ONE_SIDES),
]  # fmt: skip


def family_against_one_frame(aggregates: list[Aggregate]) -> tuple[pd.DataFrame, list[str]]:
    """A row per family, scenario trained on instead, scenario driven on and learned method, where the method
    trained on the family and the same method trained on that one scenario were both driven on it under one protocol
    (trials and evaluation seeds): :data:`AGAINST_ONE_METRICS` of each, and their difference with its interval
    and verdict (:data:`AGAINST_ONE_INTERVAL`).

    :param aggregates: every aggregate of a comparison.
    :return: the frame (columns family, one_scenario, scenario, method, seeds_family, seeds_one, trials; per
        metric ``KEY_one``, ``KEY_family``, ``KEY_difference`` with ``_low`` and ``_high``, and ``KEY_verdict``),
        in the order of ``aggregates``; and a line for each pair left out because its protocols differ.
    """
    by_key = {(a.group.trained_on, a.group.scenario, a.group.method): a for a in aggregates}
    trained_on_family = families(aggregates)
    rows, left_out = [], []
    for family in trained_on_family:
        for one in aggregates:
            group = one.group
            # A method that lkbench does not train (a classical reference) drives alike whatever it "trained on".
            if group.trained_on in trained_on_family or group.first.steps_trained == 0:
                continue
            mine = by_key.get((family, group.scenario, group.method))
            if mine is None:
                continue
            protocols = [(a.group.first.trials, a.group.first.eval_seed_base) for a in (mine, one)]
            if protocols[0] != protocols[1]:
                left_out.append(
                    f"`{group.method}` on `{group.scenario}`: trained on `{family}` {protocols[0][0]} trials from "
                    f"seed {protocols[0][1]}, on `{group.trained_on}` {protocols[1][0]} from {protocols[1][1]}"
                )
                continue
            row = {
                "family": family,
                "one_scenario": group.trained_on,
                "scenario": group.scenario,
                "method": group.method,
                "seeds_family": len(mine.group.evaluations),
                "seeds_one": len(group.evaluations),
                "trials": group.first.trials,
            }
            for key in AGAINST_ONE_METRICS:
                put_against(row, key, _AGAINST_ONE_SIDES, one, mine)
            rows.append(row)
    return pd.DataFrame(rows, columns=_AGAINST_ONE_COLUMNS), left_out  # columns: also when no pair is found


def family_against_one_markdown(frame: pd.DataFrame) -> str:
    """The rows of one (family, scenario trained on instead) pair of :func:`family_against_one_frame` as
    Markdown: per metric, trained on the one scenario, on the family, the difference and its verdict."""
    family, one = frame["family"].iloc[0], frame["one_scenario"].iloc[0]
    header = ["Method", "Driven on", f"Seeds ({family} / {one})", "Trials"]
    parts = (f"trained on {one}", f"trained on {family}", "difference", "verdict")
    header += [f"{heading}, {part}" for heading, _ in AGAINST_ONE_METRICS.values() for part in parts]
    rows = []
    for _, row in frame.iterrows():
        driven_on = test_levels_label(family) if row["scenario"] == family else str(row["scenario"])
        cells = [str(row["method"]), driven_on, f"{row['seeds_family']} / {row['seeds_one']}", str(row["trials"])]
        for key, (_, fmt) in AGAINST_ONE_METRICS.items():
            cells += against_cells(row, key, _AGAINST_ONE_SIDES, fmt)
        rows.append(cells)
    return markdown_table(header, rows)
