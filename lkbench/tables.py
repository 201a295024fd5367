"""The comparison tables of ``lkbench compare`` as Markdown, CSV and LaTeX.

The main table is the paper's (RMSE, Std, nRMSE) with the safety columns beside it; the rows the
paper reports sit under ours, labelled as reported and not measured here. The driving-quality table
has the same layout (steering smoothness, following the car ahead; no paper rows: it reports none).
The generalisation matrix has one row per method and one column per scenario a model was driven on.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd

from lkbench.aggregate import Aggregate, unpaired_difference
from lkbench.levels import evaluated_on_label
from lkbench.metrics import side_of_zero
from lkbench.termination import FAILURES, EndReason

__all__ = [
    "TABLE_METRICS",
    "DRIVING_QUALITY_METRICS",
    "PAPER_REPORTED",
    "PAPER_SCENARIOS",
    "comparison_frame",
    "driving_quality_frame",
    "to_markdown",
    "to_latex",
    "markdown_table",
    "interval_cell",
    "signed",
    "AGAINST_VERDICTS",
    "against_columns",
    "put_against",
    "against_cells",
    "generalisation_frame",
    "generalisation_markdown",
    "end_reasons_frame",
    "end_reasons_markdown",
    "MATRIX_METRICS",
    "sample_efficiency_frame",
    "SAMPLE_EFFICIENCY_METRICS",
]

TABLE_METRICS = {
    "rmse_m": ("RMSE (m)", "{:.3f}"),
    "std_m": ("Std (m)", "{:.3f}"),
    "nrmse": ("nRMSE", "{:.4f}"),
    "collision_rate": ("Collision rate", "{:.2f}"),
    "departure_rate": ("Departure rate", "{:.2f}"),
    "failure_rate": ("Failure rate", "{:.2f}"),
    "completion": ("Completion", "{:.2f}"),
    "speed_rmse_kmh": ("Speed RMSE (km/h)", "{:.1f}"),
}
"""Columns of the main table: metric key -> (heading, number format)."""
DRIVING_QUALITY_METRICS = {
    "steering_rate_rms_radps": ("Steering rate RMS (rad/s)", "{:.3f}"),
    "steering_smoothness_rad": ("Steering smoothness, CAPS Sm (rad)", "{:.4f}"),
    "lateral_jerk_rms_mps3": ("Lateral jerk RMS (m/s^3)", "{:.2f}"),
    "headway_min_s": ("Shortest headway (s)", "{:.2f}"),
    "headway_under_1s_share": ("Time under 1 s headway", "{:.3f}"),
    "ttc_min_s": ("Shortest TTC (s)", "{:.2f}"),
}
"""Columns of the driving-quality table (lower is smoother; shorter headway and TTC are closer following)."""
Metrics = dict[str, tuple[str, str]]

PAPER_REPORTED = {
    "ddpg": ("DDPG", {"rmse_m": 0.242, "std_m": 0.121, "nrmse": 0.0484}),
    "vl-safe": ("VL-SAFE", {"rmse_m": 0.198, "std_m": 0.099, "nrmse": 0.0396}),
    "blip-fuseppo": ("BLIP-FusePPO", {"rmse_m": 0.110, "std_m": 0.055, "nrmse": 0.0220}),
}
"""The paper's Table (100 trials, its own simulator): reported figures, not measured by lkbench."""
PAPER_LABEL = "reported by the paper, not measured here"
PAPER_SCENARIOS = ("curved-traffic", "paper", "paper-front")
"""The scenarios whose tables hold the paper's rows beside lkbench's: the reference task and the paper's track."""
MATRIX_METRICS = {"rmse_m": "RMSE (m)", "departure_rate": "departure rate", "failure_rate": "failure rate"}


def comparison_frame(
    aggregates: list[Aggregate], with_paper: bool = True, metrics: Metrics = TABLE_METRICS
) -> pd.DataFrame:
    """One row per method (mean and 95 % interval of every table metric), then the paper's rows.

    Columns: method, source (``measured`` or the paper label), seeds, trials, and per metric
    ``KEY``, ``KEY_low``, ``KEY_high`` (plus ``KEY_iqm*`` where there were enough seeds); NaN where a
    group's logs cannot give the metric.
    """
    rows = []
    for agg in aggregates:
        row = {
            "method": agg.group.method,
            "source": "measured",
            "seeds": len(agg.group.evaluations),
            "trials": agg.group.first.trials,
        }
        for key in metrics:
            row[key] = agg.mean.get(key, math.nan)
            row[f"{key}_low"], row[f"{key}_high"] = agg.ci95.get(key, (math.nan, math.nan))
            if agg.iqm is not None and agg.iqm_ci95 is not None:
                row[f"{key}_iqm"] = agg.iqm.get(key, math.nan)
                row[f"{key}_iqm_low"], row[f"{key}_iqm_high"] = agg.iqm_ci95.get(key, (math.nan, math.nan))
        rows.append(row)
    if with_paper:
        for name, values in PAPER_REPORTED.values():
            rows.append(
                {"method": f"{name} ({PAPER_LABEL})", "source": "paper", "seeds": math.nan, "trials": 100, **values}
            )
    return pd.DataFrame(rows)


def driving_quality_frame(aggregates: list[Aggregate]) -> pd.DataFrame:
    """The driving-quality table: :func:`comparison_frame` of :data:`DRIVING_QUALITY_METRICS`, no paper rows."""
    return comparison_frame(aggregates, with_paper=False, metrics=DRIVING_QUALITY_METRICS)


def signed(fmt: str) -> str:
    """A number format (``{:.3f}``) that shows the sign of positive numbers too (``{:+.3f}``): for differences."""
    return fmt.replace("{:", "{:+")


def interval_cell(row: pd.Series, key: str, fmt: str, suffix: str = "") -> str:
    """``row``'s ``KEY`` (``KEY`` + ``suffix``) as ``mean [low, high]`` from its ``_low`` and ``_high`` columns,
    ``mean`` alone without them, ``-`` where there is no value."""
    value = row.get(f"{key}{suffix}")
    if value is None or pd.isna(value):
        return "-"
    low, high = row.get(f"{key}{suffix}_low"), row.get(f"{key}{suffix}_high")
    text = fmt.format(value)
    if low is not None and not pd.isna(low):
        text += f" [{fmt.format(low)}, {fmt.format(high)}]"
    return text


AGAINST_VERDICTS = {-1: "better", 1: "worse", 0: "not separated"}
"""A difference's verdict by :func:`~lkbench.metrics.side_of_zero`, for metrics that are better lower."""


def against_columns(metrics: Metrics, sides: tuple[str, str]) -> list[str]:
    """The columns :func:`put_against` fills for each of ``metrics``: ``KEY_SIDE`` for both ``sides``, then
    ``KEY_difference``, each with ``_low`` and ``_high``; then ``KEY_verdict`` for every metric."""
    parts = (*sides, "difference")
    cells = [f"{key}_{part}{end}" for key in metrics for part in parts for end in ("", "_low", "_high")]
    return cells + [f"{key}_verdict" for key in metrics]


def put_against(row: dict, key: str, sides: tuple[str, str], base: Aggregate, other: Aggregate) -> None:
    """``base``'s and ``other``'s mean of ``key`` with their intervals into ``row`` under ``sides``' names, then
    ``other`` minus ``base`` (:func:`~lkbench.aggregate.unpaired_difference`) and its verdict (``-`` where the
    difference is NaN)."""
    for side, of in zip(sides, (base, other)):
        row[f"{key}_{side}"] = of.mean.get(key, math.nan)
        row[f"{key}_{side}_low"], row[f"{key}_{side}_high"] = of.ci95.get(key, (math.nan, math.nan))
    difference, low, high = unpaired_difference(other, base, key)
    row[f"{key}_difference"], row[f"{key}_difference_low"], row[f"{key}_difference_high"] = difference, low, high
    row[f"{key}_verdict"] = "-" if math.isnan(difference) else AGAINST_VERDICTS[side_of_zero(low, high)]


def against_cells(row: pd.Series, key: str, sides: tuple[str, str], fmt: str) -> list[str]:
    """The Markdown cells :func:`put_against` wrote for ``key``: both sides, the signed difference, the verdict."""
    cells = [interval_cell(row, f"{key}_{side}", fmt) for side in sides]
    return cells + [interval_cell(row, f"{key}_difference", signed(fmt)), str(row[f"{key}_verdict"])]


def _cells(frame: pd.DataFrame, metrics: Metrics) -> tuple[list[str], list[list[str]]]:
    has_iqm = "rmse_m" in metrics and any(c.endswith("_iqm") for c in frame.columns)
    header = ["Method", "Seeds", "Trials"] + [heading for heading, _ in metrics.values()]
    if has_iqm:
        header += ["IQM RMSE (m)"]
    rows = []
    for _, row in frame.iterrows():
        seeds = "-" if pd.isna(row["seeds"]) else str(int(row["seeds"]))
        cells = [str(row["method"]), seeds, str(int(row["trials"]))]
        cells += [interval_cell(row, key, fmt) for key, (_, fmt) in metrics.items()]
        if has_iqm:
            cells.append(interval_cell(row, "rmse_m", TABLE_METRICS["rmse_m"][1], "_iqm"))
        rows.append(cells)
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of ``header`` and ``rows`` (cells as text)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in rows]
    return "\n".join(lines) + "\n"


def to_markdown(frame: pd.DataFrame, metrics: Metrics = TABLE_METRICS) -> str:
    """The table of ``metrics`` as Markdown: each cell ``mean [low, high]``, ``-`` where there is no value."""
    return markdown_table(*_cells(frame, metrics))


def _latex_escape(text: str) -> str:
    specials = (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"), ("^", r"\^{}"))
    for char, escaped in specials:
        text = text.replace(char, escaped)
    return text


def to_latex(frame: pd.DataFrame, caption: str, label: str, metrics: Metrics = TABLE_METRICS) -> str:
    """The table of ``metrics`` as a LaTeX ``table`` with a ``tabular`` (no packages beyond LaTeX's own)."""
    header, rows = _cells(frame, metrics)
    out = io.StringIO()
    out.write("\\begin{table}[ht]\n\\centering\n")
    out.write(f"\\caption{{{_latex_escape(caption)}}}\n\\label{{{label}}}\n")
    out.write("\\begin{tabular}{l" + "r" * (len(header) - 1) + "}\n\\hline\n")
    out.write(" & ".join(_latex_escape(h) for h in header) + " \\\\\n\\hline\n")
    for cells in rows:
        out.write(" & ".join(_latex_escape(c) for c in cells) + " \\\\\n")
    out.write("\\hline\n\\end{tabular}\n\\end{table}\n")
    return out.getvalue()


def generalisation_frame(aggregates: list[Aggregate]) -> pd.DataFrame:
    """Long format: one row per (method, evaluated-on scenario) with :data:`MATRIX_METRICS` and intervals."""
    rows = []
    for agg in aggregates:
        g = agg.group
        row = {
            "method": g.method,
            "trained_on": g.trained_on,
            "scenario": g.scenario,
            "seeds": len(g.evaluations),
            "trials": g.first.trials,
        }
        for key in MATRIX_METRICS:
            row[key] = agg.mean[key]
            row[f"{key}_low"], row[f"{key}_high"] = agg.ci95[key]
        rows.append(row)
    return pd.DataFrame(rows)


def generalisation_markdown(
    frame: pd.DataFrame, scenarios: list[str], methods: list[str], trained_on: str | None = None
) -> str:
    """Method x scenario Markdown matrix; each cell ``RMSE m / departure rate / failure rate``."""
    header = ["Method"] + [evaluated_on_label(s, trained_on, scenarios) if trained_on else s for s in scenarios]
    rows = []
    for method in methods:
        cells = [method]
        for scenario in scenarios:
            hit = frame[(frame["method"] == method) & (frame["scenario"] == scenario)]
            if hit.empty:
                cells.append("-")
            else:
                r = hit.iloc[0]
                cells.append(f"{r['rmse_m']:.3f} m / {r['departure_rate']:.2f} / {r['failure_rate']:.2f}")
        rows.append(cells)
    return markdown_table(header, rows)


def end_reasons_frame(aggregates: list[Aggregate]) -> pd.DataFrame:
    """One row per (method, evaluated-on scenario): the share of trials ended by each :class:`EndReason`
    (mean over seeds) and the failure rate with its 95 % interval."""
    rows = []
    for agg in aggregates:
        g = agg.group
        row = {"method": g.method, "scenario": g.scenario, "seeds": len(g.evaluations), "trials": g.first.trials}
        row.update(agg.end_reasons)
        row["failure_rate"] = agg.mean["failure_rate"]
        row["failure_rate_low"], row["failure_rate_high"] = agg.ci95["failure_rate"]
        rows.append(row)
    return pd.DataFrame(rows)


def end_reasons_markdown(frame: pd.DataFrame) -> str:
    """The end-reason shares as Markdown, failures first; ``-`` where no trial ended so."""
    reasons = [r for r in EndReason if r in FAILURES] + [r for r in EndReason if r not in FAILURES]
    header = ["Method", "Evaluated on", "Seeds", "Trials"]
    header += [f"{r} (failure)" if r in FAILURES else str(r) for r in reasons] + ["Failure rate"]
    rows = []
    for _, row in frame.iterrows():
        cells = [str(row["method"]), str(row["scenario"]), str(int(row["seeds"])), str(int(row["trials"]))]
        cells += [f"{row[r]:.2f}" if row[r] > 0 else "-" for r in reasons]
        cells.append(interval_cell(row, "failure_rate", "{:.2f}"))
        rows.append(cells)
    return markdown_table(header, rows)


SAMPLE_EFFICIENCY_METRICS = ("rmse_m", "departure_rate", "completion")
"""The metrics of the sample-efficiency table and figure."""


def sample_efficiency_frame(records: pd.DataFrame, n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per method and training stage: the mean over seeds of ``rmse_m``, ``departure_rate`` and ``completion``
    and a 95 % percentile-bootstrap interval of that mean over seeds (a single seed's interval is its value).

    :param records: one row per evaluated checkpoint: method, seed, steps_trained, trials and the three metrics.
    :return: columns method, steps_trained, seeds, trials, and per metric ``KEY``, ``KEY_low``, ``KEY_high``.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for (method, steps), stage in records.groupby(["method", "steps_trained"], sort=False):
        row = {"method": method, "steps_trained": int(steps), "seeds": len(stage), "trials": int(stage.trials.min())}
        for key in SAMPLE_EFFICIENCY_METRICS:
            values = stage[key].to_numpy(dtype=float)
            means = rng.choice(values, size=(n_boot, len(values))).mean(axis=1)
            row[key] = float(values.mean())
            row[f"{key}_low"], row[f"{key}_high"] = (float(q) for q in np.percentile(means, [2.5, 97.5]))
        rows.append(row)
    return pd.DataFrame(rows).sort_values(["method", "steps_trained"], kind="stable").reset_index(drop=True)
