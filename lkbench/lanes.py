"""Where in its lane each method drives, by the lane its trial started in (lane 0 the leftmost).

A learner can keep a low RMSE while it hugs one side, or drive towards the kerb in the outer lanes only
(the reward's LiDAR term reads the guardrail): the mean signed offset per start lane shows it, with the
RMSE beside it, from the episode log's ``start_lane`` and the trial statistics.
"""

from __future__ import annotations

import pandas as pd

from lkbench.aggregate import Aggregate
from lkbench.metrics import metrics_by_group
from lkbench.tables import interval_cell, markdown_table

__all__ = ["LANE_COLUMN", "lanes_frame", "lanes_markdown"]

LANE_COLUMN = "start_lane"
"""The episode-log column of a trial's start lane; logs written before it lack it."""


def _seed_lanes(steps: pd.DataFrame | None, episodes: pd.DataFrame, lane_width_m: float, speed_kmh: float):
    codes, lanes = pd.factorize(episodes[LANE_COLUMN], sort=True)
    values = metrics_by_group(steps, episodes, lane_width_m, speed_kmh, codes)
    return pd.DataFrame(
        {
            "start_lane": lanes,
            "trials": values["episodes"],
            "mean_offset_m": values["mean_offset_m"],
            "rmse_m": values["rmse_m"],
        }
    )


def lanes_frame(aggregates: list[Aggregate]) -> tuple[pd.DataFrame, list[str]]:
    """Per method and start lane: the seeds, trials (all seeds), mean signed offset (m, positive right; the mean
    over seeds, ``_low``/``_high`` its lowest and highest seed) and RMSE (mean over seeds); and the methods left
    out because a seed's episode log has no :data:`LANE_COLUMN`."""
    frames, unlogged = [], []
    for agg in aggregates:
        logs = [(e, *e.logs()) for e in agg.group.evaluations]
        if any(LANE_COLUMN not in episodes.columns for _, _, episodes in logs):
            unlogged.append(agg.group.method)
            continue
        per_seed = [_seed_lanes(steps, episodes, e.lane_width_m, e.target_speed_kmh) for e, steps, episodes in logs]
        cells = (
            pd.concat(per_seed)
            .groupby("start_lane")
            .agg(
                seeds=("trials", "size"),
                trials=("trials", "sum"),
                mean_offset_m=("mean_offset_m", "mean"),
                mean_offset_m_low=("mean_offset_m", "min"),
                mean_offset_m_high=("mean_offset_m", "max"),
                rmse_m=("rmse_m", "mean"),
            )
        )
        frames.append(cells.reset_index().assign(method=agg.group.method))
    columns = ["method", "start_lane", "seeds", "trials", "mean_offset_m", "mean_offset_m_low"]
    columns += ["mean_offset_m_high", "rmse_m"]
    return (pd.concat(frames)[columns].reset_index(drop=True) if frames else pd.DataFrame(columns=columns)), unlogged


def lanes_markdown(frame: pd.DataFrame) -> str:
    """The lanes frame as Markdown: a row per method and start lane."""
    header = ["Method", "Start lane", "Seeds", "Trials", "Mean offset (m, + right) [lowest, highest seed]", "RMSE (m)"]
    rows = [
        [str(r["method"]), str(int(r["start_lane"])), str(int(r["seeds"])), str(int(r["trials"]))]
        + [interval_cell(r, "mean_offset_m", "{:+.3f}"), interval_cell(r, "rmse_m", "{:.3f}")]
        for _, r in frame.iterrows()
    ]
    return markdown_table(header, rows)
