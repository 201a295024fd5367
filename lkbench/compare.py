"""``lkbench compare``: run folders in, the paper's tables and figures out, with a summary.md.

Per scenario a model was trained on: the comparison table (Markdown, CSV, LaTeX), training curves
of the paper's three methods, the PID and reward ablations, steering box plots, safety bars, the
driving-quality table and figure (steering smoothness, following the car ahead); where
models were also driven on other scenarios, the generalisation matrix and its heat map; on a scenario
family, its generalisation protocol (:mod:`lkbench.generalisation`: training against test levels, the test
levels by condition, test error against the number of training levels) and, where the same methods
were also trained on one scenario, the two side by side; how the trials ended (the share of each end reason)
on every scenario. Every file is written atomically;
what was left out is listed with the reason in the summary. Last, ``comparison.json`` (:data:`RECORD`) holds
the same provenance as data (groups and their run folders, what was left out, wall times, machines, commands,
every file written): ``lkbench report`` builds the comparison's page from it and the files.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from baselines.registry import METHODS, REFERENCE_KINDS, method_label
from lkbench import __version__, claims, generalisation, lanes, plots, setting_effect, tables
from lkbench.aggregate import (
    IQM_MIN_SEEDS,
    N_BOOT,
    Aggregate,
    CompareInputError,
    Group,
    LeftOut,
    aggregate,
    find_run_folders,
    group_evaluations,
    read_evaluations,
)
from lkbench.atomic import write_json, write_with
from lkbench.evaluation_logs import metric_logs, read_steps
from lkbench.metrics import ADDED_METRIC_KEYS, LEADER_METRIC_KEYS, METRIC_KEYS, bootstrap_ci, compute_metrics
from lkbench.output_paths import check_output_folder
from lkbench.run_folder import RunFolder, RunInputError, read_json_file

__all__ = [
    "compare",
    "CompareReport",
    "CompareInputError",
    "read_run",
    "metrics_table",
    "FIGURES",
    "RECORD",
    "RECORD_FORMAT",
]

FIGURES = {
    "training_curves": (("ddpg", "vl-safe", "blip-fuseppo"), "DDPG, VL-SAFE and BLIP-FusePPO during training"),
    "pid_ablation": (("blip-fuseppo", "ppo-pid", "ppo"), "effect of the PID feature (and of the captions)"),
    "reward_ablation": (
        ("blip-fuseppo", "blip-fuseppo-linear"),
        "non-linear (paper) against linear reward; each return on its own reward",
    ),
    "captioner_ablation": (
        ("blip-fuseppo", claims.LEARNED_CAPTIONS),
        "captions from ground truth (template) against captions from the image (learned)",
    ),
}
"""Training-curve figures: name -> (methods, what it shows); drawn where two of its methods are present."""
RECORD = "comparison.json"
"""The comparison's record, beside its tables: how and when it was made, its groups (methods, seeds, run
folders), what was left out, the wall times, the machines and the commands that rerun the runs, every
file written (the page of :mod:`lkbench.report` reads it)."""
RECORD_FORMAT = "lkbench-comparison/1"
SAMPLE_EFFICIENCY_KEYS = ("steps_trained", "trials", *tables.SAMPLE_EFFICIENCY_METRICS)
"""What the sample-efficiency figure reads from each checkpoint evaluation."""


@dataclass
class CompareReport:
    """What ``compare`` grouped, left out and wrote."""

    out: Path
    aggregates: list[Aggregate]
    left_out: list[LeftOut]
    written: list[Path] = field(default_factory=list)
    claims: dict[str, list[claims.ClaimCheck]] = field(default_factory=dict)
    """The paper's findings checked, per training scenario (where two methods of one were present)."""

    def summary(self) -> dict[str, Any]:
        """The comparison as one JSON object (``lkbench compare --json``): the groups with their means,
        intervals and IQMs, the findings per training scenario, what was left out and why, the files written."""
        return {
            "out": str(self.out),
            "groups": [
                {
                    "trained_on": a.group.trained_on,
                    "scenario": a.group.scenario,
                    "method": a.group.method,
                    "seeds": a.group.seeds,
                    "mean": a.mean,
                    "ci95": a.ci95,
                    "iqm": a.iqm,
                }
                for a in self.aggregates
            ],
            "claims": {
                trained_on: json.loads(claims.claims_frame(checks).to_json(orient="records"))  # NaN -> null
                for trained_on, checks in self.claims.items()
            },
            "left_out": [{"what": item.what, "reason": item.reason} for item in self.left_out],
            "written": [str(p) for p in self.written],
        }


def _method_order(name: str) -> int:
    names = list(METHODS)
    return names.index(name) if name in names else len(names)


def _write_text(path: Path, text: str, written: list[Path]) -> None:
    write_with(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    written.append(path)


def _write_csv(path: Path, frame: pd.DataFrame, written: list[Path]) -> None:
    write_with(path, lambda tmp: frame.to_csv(tmp, index=False))
    written.append(path)


def _train_logs(groups: list[Group]) -> dict[str, list[pd.DataFrame]]:
    return {g.method: [pd.read_csv(e.run.train_log_path) for e in g.evaluations] for g in groups}


def _steering_deg(group: Group) -> np.ndarray:
    logged = (read_steps(e.files, ["steering"])["steering"] for e in group.evaluations)
    return np.degrees(np.concatenate([steering.to_numpy(dtype=float) for steering in logged]))


def _protocol_line(agg: Aggregate) -> str:
    e = agg.group.first
    if e.outside:
        trained = f", {e.steps_trained} steps" if e.steps_trained else ", if at all"
        steps = f"an outside policy (trained outside lkbench{trained})"
    else:
        steps = f"{e.steps_trained} training steps" if e.steps_trained else "no training"
    return (
        f"`{method_label(agg.group.method)}`: budget `{e.budget}`, {steps}, seeds {agg.group.seeds}, {e.trials} trials "
        f"(seeds {e.eval_seed_base}..{e.eval_seed_base + e.trials - 1})"
    )


def _labelled(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with each reference row's method named with its kind (``pid (reference: oracle)``), for the
    tables people read; the CSV files keep the plain names."""
    return frame.assign(method=frame["method"].map(method_label))


def _reference_lines(aggregates: list[Aggregate]) -> list[str]:
    """What each kind of reference row present means: ground truth, or the learners' sensors only."""
    present = {METHODS[a.group.method].reference: a.group.method for a in aggregates if a.group.method in METHODS}
    return [
        f"Reference `{kind}` (`{method}`): {meaning}."
        for kind, meaning in REFERENCE_KINDS.items()
        if (method := present.get(kind)) is not None
    ]


def _write_home(
    trained_on: str, home: list[Aggregate], checks: list[claims.ClaimCheck], out: Path, written: list[Path]
) -> list[str]:
    """Table, findings and figures of the methods evaluated on the scenario they were trained on; summary lines."""
    lines = [f"## Trained and evaluated on `{trained_on}`", ""]
    lines += [f"- {_protocol_line(a)}" for a in home]
    with_paper = trained_on in tables.PAPER_SCENARIOS  # elsewhere the paper's rows hold nothing to compare
    frame = tables.comparison_frame(home, with_paper=with_paper)
    stem = f"table_{trained_on}"
    _write_text(out / f"{stem}.md", tables.to_markdown(_labelled(frame)), written)
    _write_csv(out / f"{stem}.csv", frame, written)
    caption = f"Lane keeping on {trained_on}: mean over seeds [95 % bootstrap interval]" + (
        f"; the last rows are {tables.PAPER_LABEL}" if with_paper else ""
    )
    _write_text(out / f"{stem}.tex", tables.to_latex(_labelled(frame), caption, f"tab:{trained_on}"), written)
    iqm_note = (
        f" IQM: rliable's interquartile mean over seeds, for methods with {IQM_MIN_SEEDS} or more."
        if any(a.iqm is not None for a in home)
        else ""
    )
    lines += [
        "",
        f"Mean over seeds, [95 % interval]: a two-level bootstrap ({N_BOOT} resamples) that resamples seeds "
        "and, within each, its trials. "
        + (
            f"The paper's rows are its own figures (its simulator, its budget): {tables.PAPER_LABEL}."
            if with_paper
            else f"The paper's rows sit beside {', '.join(tables.PAPER_SCENARIOS)} only."
        )
        + iqm_note,
        "",
        tables.to_markdown(_labelled(frame)),
        *(f"{line}\n" for line in _reference_lines(home)),
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv), [{stem}.tex]({stem}.tex).",
        "",
    ]

    lines += _write_claims(trained_on, checks, out, written)
    by_method = {a.group.method: a for a in home}
    learned = [a.group for a in home if a.group.first.steps_trained > 0]
    train_logs = _train_logs(learned)
    for name, (methods, what) in FIGURES.items():
        chosen = [g for g in learned if g.method in methods]
        if len(chosen) < 2:
            lines.append(f"- `{name}` not drawn: needs two of {', '.join(methods)} (trained).")
            continue
        path = out / f"{name}_{trained_on}.png"
        logs = {g.method: train_logs[g.method] for g in chosen}
        plots.training_curves(logs, chosen[0].first.steps_trained, path, f"{trained_on}: {what}")
        written.append(path)
        lines.append(f"![{name}]({path.name})")
    lines += _write_reward_terms(trained_on, learned, train_logs, out, written)
    lines += _write_sample_efficiency(trained_on, learned, out, written)
    path = out / f"steering_{trained_on}.png"
    plots.steering_boxes(
        {m: _steering_deg(a.group) for m, a in by_method.items()},
        path,
        f"{trained_on}: steering angle during the evaluation trials",
    )
    written.append(path)
    path_safety = out / f"safety_{trained_on}.png"
    plots.safety_bars(home, path_safety, f"{trained_on}: safety over the evaluation trials (95 % intervals)")
    written.append(path_safety)
    lines += ["", f"![steering]({path.name})", "", f"![safety]({path_safety.name})", ""]
    return lines + _write_driving_quality(trained_on, home, out, written) + _write_lanes(trained_on, home, out, written)


def _write_reward_terms(
    trained_on: str, learned: list[Group], train_logs: dict[str, list[pd.DataFrame]], out: Path, written: list[Path]
) -> list[str]:
    """The reward terms and failures during training (:func:`~lkbench.plots.reward_term_curves`), of the seeds
    whose ``train.csv`` logged them (an lkbench's since); summary lines, none without such a seed."""
    logs = {
        method: with_terms
        for method, seed_logs in train_logs.items()
        if (with_terms := [log for log in seed_logs if "end_reason" in log.columns])
    }
    if not logs:
        return []
    path = out / f"reward_terms_{trained_on}.png"
    steps = max(g.first.steps_trained for g in learned)
    plots.reward_term_curves(logs, steps, path, f"{trained_on}: what the learners were paid for during training")
    written.append(path)
    return [
        "",  # after the list of figures not drawn
        "What each learner was paid for while it trained, term by term, and how often its training episodes ended "
        "in a failure (the seeds whose training log holds them):",
        "",
        f"![reward terms]({path.name})",
        "",
    ]


def _write_driving_quality(trained_on: str, home: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """The driving-quality table (Markdown, CSV, LaTeX) and figure; summary lines."""
    frame = tables.driving_quality_frame(home)
    stem = f"driving_quality_{trained_on}"
    metrics = tables.DRIVING_QUALITY_METRICS
    markdown = tables.to_markdown(_labelled(frame), metrics)
    _write_text(out / f"{stem}.md", markdown, written)
    _write_csv(out / f"{stem}.csv", frame, written)
    caption = f"Driving quality on {trained_on}: mean over seeds [95 % bootstrap interval]"
    _write_text(out / f"{stem}.tex", tables.to_latex(_labelled(frame), caption, f"tab:{stem}", metrics), written)
    plots.driving_quality(home, out / f"{stem}.png", f"{trained_on}: driving quality over the evaluation trials")
    written.append(out / f"{stem}.png")
    unlogged = [method_label(a.group.method) for a in home if not set(LEADER_METRIC_KEYS) <= set(a.mean)]
    note = (
        [
            f"Headway and time to collision `-` for {', '.join(f'`{m}`' for m in unlogged)}: their logs were "
            "written before the leader's gap and speed were logged (evaluating the runs again logs them).",
            "",
        ]
        if unlogged
        else []
    )
    return [
        f"### Driving quality on `{trained_on}`",
        "",
        "How smoothly each method steers (the RMS steering rate, the CAPS smoothness Sm of the steering angle "
        "over 5 s windows, the RMS lateral jerk: lower is smoother) and how closely it follows the car ahead in "
        "its lane (each trial's shortest time headway, averaged over the trials that have a leader; the share of "
        "the time under 1 s of headway; each trial's shortest time to collision, their harmonic mean); mean over "
        "seeds [95 % interval].",
        "",
        markdown,
        *note,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv), [{stem}.tex]({stem}.tex).",
        "",
        f"![driving quality]({stem}.png)",
        "",
    ]


def _write_lanes(trained_on: str, home: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """Where each method drives in its lane, by start lane (Markdown, CSV); summary lines."""
    frame, unlogged = lanes.lanes_frame(home)
    if frame.empty:
        return []
    stem = f"lanes_{trained_on}"
    markdown = lanes.lanes_markdown(_labelled(frame))
    _write_text(out / f"{stem}.md", markdown, written)
    _write_csv(out / f"{stem}.csv", frame, written)
    left_out = ", ".join(f"`{method_label(m)}`" for m in unlogged)
    note = [f"Not shown: {left_out}, whose logs were written before the start lane was logged.", ""] if unlogged else []
    return [
        f"### Where in the lane on `{trained_on}`",
        "",
        "The mean signed offset from the lane centre (positive: right of it) of the trials that started in each "
        "lane (lane 0 the leftmost), mean over seeds [the lowest and the highest seed's], and their RMSE.",
        "",
        markdown,
        *note,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
    ]


def _write_claims(trained_on: str, checks: list[claims.ClaimCheck], out: Path, written: list[Path]) -> list[str]:
    """The paper's findings checked on this scenario's table (``lkbench.claims``); summary lines."""
    if not claims.any_measured(checks):
        return ["- The paper's findings not checked: each needs two of its methods in the comparison.", ""]
    frame = claims.claims_frame(checks)
    stem = f"claims_{trained_on}"
    markdown = claims.claims_markdown(checks)
    _write_text(out / f"{stem}.md", markdown, written)
    _write_csv(out / f"{stem}.csv", frame, written)
    return [
        f"### The paper's findings on `{trained_on}`",
        "",
        "Each: the difference of the two methods' means over seeds (the paper's worse minus its better; "
        "positive where the paper's direction is measured) with a 95 % interval from the two groups' "
        "bootstrap replicates. *holds*: the interval is above 0; *reversed*: below 0; *not separated*: it "
        "holds 0. The IQM columns run the same test on the two methods' interquartile means over seeds "
        f"(where both have {IQM_MIN_SEEDS} seeds or more): a check that one outlying seed does not carry the verdict.",
        "",
        markdown,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
    ]


def _write_sample_efficiency(trained_on: str, learned: list[Group], out: Path, written: list[Path]) -> list[str]:
    """The sample-efficiency table and figure from the runs' checkpoint evaluations; summary lines."""
    records = [
        {"method": g.method, "seed": e.seed, **{k: result[k] for k in SAMPLE_EFFICIENCY_KEYS}}
        for g in learned
        for e in g.evaluations
        for result in e.run.checkpoint_evaluations()
    ]
    if not records:
        return [
            "- `sample_efficiency` not drawn: no checkpoint evaluations "
            "(`lkbench eval DIR --checkpoints`; the `standard` budget makes them).",
            "",
        ]
    frame = tables.sample_efficiency_frame(pd.DataFrame(records))
    stem = f"sample_efficiency_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    plots.sample_efficiency(
        frame, out / f"{stem}.png", f"{trained_on}: the deterministic policy at each stage of training"
    )
    written.append(out / f"{stem}.png")
    return [
        "",
        f"Sample efficiency: each checkpoint's deterministic policy on the first {int(frame.trials.min())} trials, "
        f"mean over seeds [95 % bootstrap interval over seeds] ([{stem}.csv]({stem}.csv)).",
        "",
        f"![sample efficiency]({stem}.png)",
        "",
    ]


def _write_generalisation(trained_on: str, aggs: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    scenarios = [trained_on] + sorted({a.group.scenario for a in aggs} - {trained_on})
    # A stable sort of the methods in the order read: variants (1, 10, 100 training levels) keep theirs.
    methods = sorted(dict.fromkeys(a.group.method for a in aggs), key=_method_order)
    frame = tables.generalisation_frame(aggs)
    stem = f"generalisation_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    matrix = tables.generalisation_markdown(_labelled(frame), scenarios, [method_label(m) for m in methods], trained_on)
    _write_text(out / f"{stem}.md", matrix, written)
    plots.generalisation_heatmap(
        frame,
        methods,
        scenarios,
        trained_on,
        out / f"{stem}.png",
        f"trained on {trained_on}, driven on each scenario (mean over seeds)",
    )
    written.append(out / f"{stem}.png")
    trials = ", ".join(f"{s}: {int(frame[frame.scenario == s].trials.iloc[0])}" for s in scenarios)
    return [
        f"## Generalisation: trained on `{trained_on}`",
        "",
        f"RMSE / departure rate / failure rate, mean over seeds (trials per scenario: {trials}); the models keep "
        "the sensing, reward and termination settings they were trained with.",
        "",
        matrix,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
        f"![generalisation]({stem}.png)",
        "",
    ]


def _write_family(trained_on: str, aggs: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """The generalisation protocol on the family ``trained_on`` (:mod:`lkbench.generalisation`): the gap
    table, the figure against the number of training levels, the test levels by condition; summary lines."""
    frame = generalisation.gap_frame(aggs)
    stem = f"generalisation_gap_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    markdown = generalisation.gap_markdown(_labelled(frame))
    _write_text(out / f"{stem}.md", f"{trained_on}: {generalisation.GAP_INTERVAL}.\n\n{markdown}", written)
    unevaluated = [f"`{method_label(m)}`" for m, n in zip(frame.method, frame.trials_training) if pd.isna(n)]
    lines = [
        f"## Generalisation to unseen levels: trained on `{trained_on}`",
        "",
        "Each method (a row per count of training levels) on the levels it trained on (`lkbench eval DIR --levels "
        "training`) and on the test levels, which no training draws; "
        f"{generalisation.GAP_INTERVAL}. A positive gap: worse on the unseen levels. A method that does not "
        "learn (`pid`) has a gap too: how the two sets of levels differ, the baseline for a learner's gap on "
        "the same levels.",
        "",
        markdown,
        *([f"Not evaluated on their training levels (gap `-`): {', '.join(unevaluated)}.", ""] if unevaluated else []),
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
    ]
    if frame.groupby("base_method").train_levels.nunique().max() > 1:
        path = out / f"training_levels_{trained_on}.png"
        generalisation.training_levels_figure(
            frame, path, f"trained on {trained_on}: the test levels against the number of training levels"
        )
        written.append(path)
        lines += [f"![training levels]({path.name})", ""]
    else:
        lines += ["- `training_levels` not drawn: needs a method's runs on two or more counts of training levels.", ""]
    return lines + _write_conditions(trained_on, generalisation.on_test_levels(aggs), out, written)


def _write_conditions(trained_on: str, tests: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """The test levels broken down by condition (table and heat map); summary lines."""
    frame, unlogged = generalisation.conditions_frame(tests)
    note = [
        f"- Not broken down: {', '.join(f'`{method_label(m)}`' for m in unlogged)}: their test levels' episode logs "
        "were written before they held each trial's conditions (`lkbench eval DIR --replace` logs them).",
        "",
    ]
    lines = [f"### The test levels by condition: trained on `{trained_on}`", ""]
    if frame.empty:
        return lines + note
    stem = f"conditions_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    _write_text(out / f"{stem}.md", generalisation.conditions_markdown(_labelled(frame)), written)
    generalisation.conditions_heatmap(frame, out / f"{stem}.png", f"trained on {trained_on}: the test levels")
    written.append(out / f"{stem}.png")
    bins = ", ".join(generalisation.WEAR_BINS)
    return lines + [
        f"RMSE and failure rate per cell of lighting x weather x marking wear (the share of the paint worn off, "
        f"in bins {bins}) over the test levels, mean over seeds; trials: the test levels in the cell, the same "
        "for every seed. No intervals: a cell holds a few trials.",
        "",
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
        f"![test levels by condition]({stem}.png)",
        "",
        *(note if unlogged else []),
    ]


def _write_family_against_one(aggs: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """Each method trained on a family beside the same method trained on one scenario, on the scenarios both
    were driven on (:func:`~lkbench.generalisation.family_against_one_frame`): a table per scenario trained on
    instead, one file per family; summary lines, none without such a pair."""
    frame, mismatched = generalisation.family_against_one_frame(aggs)
    lines: list[str] = []
    for family, rows in frame.groupby("family", sort=False):
        stem = f"family_against_one_{family}"
        _write_csv(out / f"{stem}.csv", rows, written)
        tables = [
            generalisation.family_against_one_markdown(_labelled(pair))
            for _, pair in rows.groupby("one_scenario", sort=False)
        ]
        _write_text(out / f"{stem}.md", f"{generalisation.AGAINST_ONE_INTERVAL}.\n\n" + "\n".join(tables), written)
        instead = ", ".join(f"`{one}`" for one in dict.fromkeys(rows["one_scenario"]))
        lines += [
            f"## Trained on `{family}` against trained on one scenario ({instead})",
            "",
            "What training on the family's levels changes, method by method, on the scenarios that the runs trained "
            f"on one scenario were driven on too; {generalisation.AGAINST_ONE_INTERVAL}.",
            "",
            *tables,
            f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
            "",
        ]
    if mismatched:
        lines += ["Not set side by side, their protocols differ:", "", *(f"- {line}" for line in mismatched), ""]
    return lines


def _write_setting_effect(trained_on: str, aggs: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    """Each method learned with a setting beside itself without it, on every scenario both were driven on
    (:func:`~lkbench.setting_effect.setting_effect_frame`); summary lines, none without such a pair."""
    frame = setting_effect.setting_effect_frame(aggs)
    if frame.empty:
        return []
    stem = f"setting_effect_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    markdown = setting_effect.setting_effect_markdown(frame)
    _write_text(out / f"{stem}.md", f"{setting_effect.EFFECT_INTERVAL}.\n\n{markdown}", written)
    return [
        f"## With a setting against without it: trained on `{trained_on}`",
        "",
        "What a setting of the learning (CAPS, the headway reward, a captioner) changes, method by method, on "
        f"every scenario driven on with it and without; {setting_effect.EFFECT_INTERVAL}.",
        "",
        markdown,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
    ]


def _write_end_reasons(trained_on: str, aggs: list[Aggregate], out: Path, written: list[Path]) -> list[str]:
    frame = tables.end_reasons_frame(aggs)
    stem = f"end_reasons_{trained_on}"
    _write_csv(out / f"{stem}.csv", frame, written)
    markdown = tables.end_reasons_markdown(_labelled(frame))
    _write_text(out / f"{stem}.md", markdown, written)
    return [
        f"## How the trials end: trained on `{trained_on}`",
        "",
        "The share of trials that each end reason ended, mean over seeds. A failure ends the trial with the "
        "reward's failure penalty; `departure_rate` counts only `lane_departure` and `off_road`, "
        "`collision_rate` only `collision`; the failure rate [95 % interval] counts them all. The others end a "
        "trial that was still driving (`duration`: its time ran out; `end_of_road`).",
        "",
        markdown,
        f"Files: [{stem}.md]({stem}.md), [{stem}.csv]({stem}.csv).",
        "",
    ]


def _commands(aggs: list[Aggregate]) -> list[str]:
    seen, lines = set(), []
    for agg in aggs:
        for e in agg.group.evaluations:
            if e.suffix:  # evaluations elsewhere record no command; these are their only parameters
                elsewhere = "--levels training" if e.levels == "training" else f"--scenario {e.scenario}"
                command = f"lkbench eval {e.folder} {elsewhere} --trials {e.trials}"
            else:
                command = shlex.join(e.command) if e.command else f"(not recorded: {e.folder}/config.yaml)"
            if command not in seen:
                seen.add(command)
                lines.append(command)
    return lines


def _wall_time_record(aggs: list[Aggregate]) -> dict:
    """Per method trained and evaluated on one scenario: its runs, those timed and their mean and total
    wall seconds (training and evaluation, evaluations on other scenarios); and how many went untimed."""
    elsewhere: dict[Path, float] = {}
    for agg in aggs:
        for e in agg.group.evaluations:
            if e.suffix:
                elsewhere[e.folder] = elsewhere.get(e.folder, 0.0) + e.wall_s
    rows, untimed = [], 0
    for agg in aggs:
        if agg.group.scenario != agg.group.trained_on:
            continue
        timed = [(e, wall) for e in agg.group.evaluations if (wall := e.run.wall_s()) is not None]
        untimed += len(agg.group.evaluations) - len(timed)
        walls = [wall for _, wall in timed]
        others = [elsewhere.get(e.folder, 0.0) for e, _ in timed]
        rows.append(
            {
                "method": agg.group.method,
                "runs": len(agg.group.evaluations),
                "timed": len(timed),
                "mean_s": float(np.mean(walls)) if timed else None,
                "mean_other_s": float(np.mean(others)) if timed else None,
                "total_s": float(sum(walls) + sum(others)) if timed else None,
            }
        )
    return {"rows": rows, "untimed": untimed}


def _wall_times(record: dict, machines: dict) -> list[str]:
    """The wall-time table and the machines (:func:`_wall_time_record`, :func:`_machine_record`) as Markdown."""
    lines = [
        f"| {row['method']} | {row['runs']} | {row['timed']} | "
        + (
            f"{row['mean_s']:.0f} | {row['mean_other_s']:.0f} | {row['total_s']:.0f} |"
            if row["timed"]
            else "- | - | - |"
        )
        for row in record["rows"]
    ]
    untimed = record["untimed"]
    note = (
        [
            "",
            f"{untimed} run(s) not timed: an older lkbench resumed them and kept only the time of their last part.",
        ]
        if untimed
        else []
    )
    return (
        [
            "Over every part of a run that was stopped and resumed; the means and totals are those of the timed runs.",
            "",
            "| method | runs | timed | mean s per run: train + evaluation | mean s per run: other scenarios "
            "| total s |",
            "|---|---|---|---|---|---|",
        ]
        + lines
        + note
        + [""]
        + _machines(machines)
    )


def _machine_record(aggs: list[Aggregate]) -> dict:
    """Each machine the runs worked on and how many did; the runs that moved, may have moved, or were resumed
    by an older lkbench (only their first part's machine known)."""
    runs = {e.folder: e for agg in aggs for e in agg.group.evaluations}
    counts = Counter(machine for e in runs.values() for machine in e.machines)
    return {
        "runs_on": dict(sorted(counts.items())),
        "moved": sum(len(e.machines) > 1 and e.machines_detailed for e in runs.values()),
        "perhaps_moved": sum(len(e.machines) > 1 and not e.machines_detailed for e in runs.values()),
        "first_part_only": sum(not e.machines_known for e in runs.values()),
    }


def _machines(record: dict) -> list[str]:
    """The machines (:func:`_machine_record`) as Markdown: fp32 runs cannot repeat bit for bit on a CPU
    whose kernels use another instruction set."""
    moved, perhaps_moved, partly = record["moved"], record["perhaps_moved"], record["first_part_only"]
    return (
        ["Machines the runs worked on (a run stopped and resumed on another counts on each):", ""]
        + [f"- {machine}: {n} run(s)" for machine, n in record["runs_on"].items()]
        + (["", f"{moved} run(s) worked on more than one machine."] if moved else [])
        + (
            [
                "",
                f"{perhaps_moved} run(s) resumed after a part whose record names no CPU model:"
                " whether they moved to another machine is not known.",
            ]
            if perhaps_moved
            else []
        )
        + (
            ["", f"{partly} run(s) resumed by an older lkbench: only the machine of their first part is recorded."]
            if partly
            else []
        )
    )


def _group_record(agg: Aggregate, out: Path) -> dict:
    """One group as the comparison's record holds it: its protocol, seeds and run folders (relative to the
    comparison's folder, so that the record holds wherever the two are moved together)."""
    e = agg.group.first
    return {
        "trained_on": agg.group.trained_on,
        "scenario": agg.group.scenario,
        "method": agg.group.method,
        "label": method_label(agg.group.method),
        "budget": e.budget,
        "steps_trained": e.steps_trained,
        "outside": e.outside,
        "trials": e.trials,
        "eval_seed_base": e.eval_seed_base,
        "seeds": agg.group.seeds,
        "runs": [Path(os.path.relpath(x.folder.resolve(), out.resolve())).as_posix() for x in agg.group.evaluations],
    }


def compare(paths: Sequence[Path], out: Path, command: Sequence[str] = ()) -> CompareReport:
    """Read run folders, group and aggregate their evaluations, write tables, figures and ``summary.md``.

    Raises :class:`CompareInputError` for bad paths or when nothing finished is left to compare, and an
    :class:`~lkbench.errors.InputError` for an ``out`` that cannot hold the comparison, before reading any run.
    """
    # A comparison is remade from its runs: an earlier one's files in ``out`` are replaced.
    out = check_output_folder(out, "--out", written=(), replace=True)
    folders, left_out = find_run_folders(paths)
    evaluations, skipped = read_evaluations(folders)
    left_out += skipped
    if not evaluations:
        reasons = "; ".join(f"{item.what}: {item.reason}" for item in left_out) or "no run folders"
        raise CompareInputError(f"nothing to compare: {reasons}")
    groups, skipped = group_evaluations(evaluations)
    left_out += skipped
    groups.sort(key=lambda g: (g.trained_on, g.scenario != g.trained_on, g.scenario, _method_order(g.method)))
    aggregates = [aggregate(g) for g in groups]
    # The summary and the record are written last: an interrupted compare leaves neither, never an old one
    # beside new tables.
    for last in ("summary.md", RECORD):
        (out / last).unlink(missing_ok=True)
    written: list[Path] = []
    checked: dict[str, list[claims.ClaimCheck]] = {}

    made_by, made_at = list(command) or ["lkbench", "compare"], time.strftime("%Y-%m-%d %H:%M")
    lines = [
        "# lkbench comparison",
        "",
        f"Made by `{shlex.join(made_by)}` on {made_at} from {len(folders)} finished run folders.",
        "",
    ]
    for trained_on in dict.fromkeys(a.group.trained_on for a in aggregates):
        mine = [a for a in aggregates if a.group.trained_on == trained_on]
        home = [a for a in mine if a.group.scenario == trained_on]
        if home:
            checks = claims.check_claims(home)
            if claims.any_measured(checks):
                checked[trained_on] = checks
            lines += _write_home(trained_on, home, checks, out, written)
        if len({a.group.scenario for a in mine}) > 1:
            lines += _write_generalisation(trained_on, mine, out, written)
        if generalisation.on_test_levels(home):
            lines += _write_family(trained_on, mine, out, written)
        lines += _write_setting_effect(trained_on, mine, out, written)
        lines += _write_end_reasons(trained_on, mine, out, written)
    lines += _write_family_against_one(aggregates, out, written)
    lines += ["## Left out", ""]
    lines += [f"- `{item.what}`: {item.reason}" for item in left_out] or ["Nothing: every evaluation found was used."]
    wall_time, machines, commands = _wall_time_record(aggregates), _machine_record(aggregates), _commands(aggregates)
    lines += ["", "## Wall time", ""] + _wall_times(wall_time, machines)
    lines += ["", "## Commands that rerun these runs", ""]
    lines += ["Each as recorded, with the precision pinned where `auto` chose it (it depends on the CPU).", ""]
    lines += ["```", *commands, "```", ""]
    _write_text(out / "summary.md", "\n".join(lines), written)
    record = {
        "format": RECORD_FORMAT,
        "lkbench": __version__,
        "command": made_by,
        "made": made_at,
        "run_folders": len(folders),
        "groups": [_group_record(a, out) for a in aggregates],
        "left_out": [{"what": item.what, "reason": item.reason} for item in left_out],
        "wall_time": wall_time,
        "machines": machines,
        "commands": commands,
        "files": [path.name for path in [*written, out / RECORD]],
    }
    written.append(write_json(out / RECORD, record))
    return CompareReport(out, aggregates, left_out, written, checked)


def read_run(folder: Path) -> dict:
    """The ``eval.json`` of a finished run folder; a folder that is not finished is refused."""
    run = RunFolder(folder)
    run.require_complete()
    path = run.evaluation().json_path
    data = read_json_file(path)
    required = ("method", "seed", "budget", "steps_trained", *(k for k in METRIC_KEYS if k not in ADDED_METRIC_KEYS))
    missing = [key for key in required if key not in data]
    if missing:
        raise RunInputError(
            f"{path}: missing {', '.join(missing)} (allowed: the file as lkbench wrote it; "
            f"remake it with `lkbench eval {folder} --replace`)"
        )
    return data


def _with_metrics_from_logs(folder: Path, data: dict) -> tuple[dict, list[str]]:
    """An ``eval.json``'s ``data`` with the metrics it lacks computed from its evaluation's logs, as the
    evaluation computes them (intervals included), where the logs hold what they need; and those keys."""
    files = RunFolder(folder).evaluation()
    missing = [key for key in METRIC_KEYS if key not in data]
    if not missing or not files.finished() or not {"lane_width_m", "target_speed_kmh"} <= set(data):
        return data, []
    logs = metric_logs(files)
    scale = (float(data["lane_width_m"]), float(data["target_speed_kmh"]))
    metrics, ci = compute_metrics(*logs, *scale), bootstrap_ci(*logs, *scale, seed=0)
    added = [key for key in missing if key in metrics]
    intervals = {**data.get("ci95", {}), **{key: list(ci[key]) for key in added if key in ci}}
    return {**data, **{key: metrics[key] for key in added}, "ci95": intervals}, added


def _shown(value: float | None) -> str:
    """A metric or bound as ``show`` prints it: 4 significant digits; ``-`` for none (JSON's null: not finite)."""
    return "-" if value is None or math.isnan(value) else f"{value:.4g}"


def metrics_table(folders: list[Path]) -> str:
    """A Markdown table: one column per run (method, seed, budget, steps, precision), one row per metric.

    A metric that the lkbench which wrote an ``eval.json`` did not have yet is computed from the
    evaluation's logs (and said so under the table); ``-`` where the logs cannot give it either (the
    leader metrics of logs written before the leader was logged)."""
    runs, recomputed = [], set()
    for folder in folders:
        data, added = _with_metrics_from_logs(folder, read_run(folder))
        runs.append(data)
        recomputed.update(added)
    header = ["metric"] + [
        f"{r['method']} (seed {r['seed']}, {r['budget']}, {r['steps_trained']} steps"
        + (f", {r['precision']})" if "precision" in r else ")")
        for r in runs
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key in METRIC_KEYS:
        cells = []
        for r in runs:
            if key not in r:
                cells.append("-")
                continue
            value, ci = r[key], r.get("ci95", {}).get(key)
            text = _shown(value) if value is None or isinstance(value, float) else str(value)
            cells.append(f"{text} [{_shown(ci[0])}, {_shown(ci[1])}]" if ci else text)  # one precision for both
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    if recomputed:
        shown = ", ".join(key for key in METRIC_KEYS if key in recomputed)
        lines += ["", f"Computed from the evaluation logs (an older lkbench wrote eval.json without them): {shown}."]
    return "\n".join(lines)
