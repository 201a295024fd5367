"""What a learning setting changes (``lkbench compare``): a method learned with a setting beside itself without it.

The settings are those a group's name shows (:func:`~lkbench.aggregate.shown_method`): CAPS' smoothness terms, the
headway reward, the PID feature's speed offset, a captioner other than the template. Each group learned with one is
set beside the group of the same method learned without any, where both trained on the same scenario (and the same
training levels of a family) and were driven on the same scenario, which a comparison holds under one protocol
(:func:`~lkbench.aggregate.group_evaluations`): per scenario driven on, :data:`EFFECT_METRICS` of each, and the
difference (with the setting minus without) with its interval and verdict (:data:`EFFECT_INTERVAL`). Training on
fewer of a family's levels is the generalisation's question (:mod:`lkbench.generalisation`), not a setting here.
"""

from __future__ import annotations

import pandas as pd

from lkbench.aggregate import N_BOOT, Aggregate
from lkbench.levels import driven_on_label
from lkbench.tables import (
    DRIVING_QUALITY_METRICS,
    TABLE_METRICS,
    Metrics,
    against_cells,
    against_columns,
    markdown_table,
    put_against,
)

__all__ = ["EFFECT_METRICS", "EFFECT_INTERVAL", "setting_effect_frame", "setting_effect_markdown"]

EFFECT_METRICS: Metrics = {
    "rmse_m": TABLE_METRICS["rmse_m"],
    "failure_rate": TABLE_METRICS["failure_rate"],
    "steering_std": ("Steering std (rad)", "{:.3f}"),
    "steering_smoothness_rad": DRIVING_QUALITY_METRICS["steering_smoothness_rad"],
    "headway_under_1s_share": DRIVING_QUALITY_METRICS["headway_under_1s_share"],
}
"""The metrics of the table, every one better lower: key -> (heading, number format)."""
EFFECT_INTERVAL = (
    f"mean over seeds [95 % interval]; the difference is with the setting minus without it, its interval the "
    f"percentile interval of the differences of the two groups' two-level bootstrap replicates ({N_BOOT} each; the "
    "two are different runs, so drawn apart); *better* or *worse* (with the setting) where the interval is below or "
    "above 0, *not separated* where it holds 0, `-` where a log lacks what the metric needs"
)
"""What the table's values, intervals and verdicts are (its caption)."""
_SIDES = ("without", "with")
_COLUMNS = [
    "trained_on", "scenario", "levels", "method", "with_setting", "seeds_without", "seeds_with", "trials",
    *against_columns(EFFECT_METRICS, _SIDES),
]  # fmt: skip


def _pairing(agg: Aggregate) -> tuple:
    first = agg.group.first
    return (first.trained_on, first.scenario, first.train_levels, first.levels, first.registered_method)


def setting_effect_frame(aggregates: list[Aggregate]) -> pd.DataFrame:
    """A row per group learned with a setting whose method has a group learned without any, trained on the same
    scenario and driven on the same one: :data:`EFFECT_METRICS` of both and their difference.

    :param aggregates: every aggregate of a comparison.
    :return: the frame (columns trained_on, scenario, levels (a family's ``test`` levels or None), method,
        with_setting, seeds_without, seeds_with, trials; per metric ``KEY_without``, ``KEY_with``,
        ``KEY_difference`` with ``_low`` and ``_high``, and ``KEY_verdict``), in the order of ``aggregates``.
    """
    # base_method is the name without a training-level count: equal to the method's own name, no setting is on.
    plain = {_pairing(a): a for a in aggregates if a.group.first.base_method == a.group.first.registered_method}
    rows = []
    for agg in aggregates:
        first = agg.group.first
        without = plain.get(_pairing(agg))
        if without is None or without is agg:
            continue
        row = {
            "trained_on": first.trained_on,
            "scenario": first.scenario,
            "levels": first.levels,
            "method": without.group.method,
            "with_setting": agg.group.method,
            "seeds_without": len(without.group.evaluations),
            "seeds_with": len(agg.group.evaluations),
            "trials": first.trials,
        }
        for key in EFFECT_METRICS:
            put_against(row, key, _SIDES, without, agg)
        rows.append(row)
    return pd.DataFrame(rows, columns=_COLUMNS)  # columns: also when no pair is found


def setting_effect_markdown(frame: pd.DataFrame) -> str:
    """The rows of :func:`setting_effect_frame` as Markdown: per metric, without the setting, with it, the
    difference and its verdict."""
    header = ["With the setting", "Driven on", "Seeds (without / with)", "Trials"]
    parts = ("without", "with", "difference", "verdict")
    header += [f"{heading}, {part}" for heading, _ in EFFECT_METRICS.values() for part in parts]
    rows = []
    for _, row in frame.iterrows():
        driven_on = driven_on_label(str(row["scenario"]), str(row["trained_on"]), row["levels"] == "test")
        seeds = f"{row['seeds_without']} / {row['seeds_with']}"
        cells = [str(row["with_setting"]), driven_on, seeds, str(row["trials"])]
        for key, (_, fmt) in EFFECT_METRICS.items():
            cells += against_cells(row, key, _SIDES, fmt)
        rows.append(cells)
    return markdown_table(header, rows)
