"""``lkbench report DIR``: a comparison folder's page, ``DIR/index.html``, for a person to read and watch.

The page is built from what ``lkbench compare`` wrote into the folder and nothing else: its record
(``comparison.json``: groups, protocol, left out, wall times, machines, commands), its CSV tables and its
figures; with ``--clips`` (:mod:`lkbench.clips`) also each method's trial 0 beside ``pid``'s. Every table
sorts by a click on a column's heading; the paper's findings show their verdicts.

It opens from disk with no server and no network: the style and the one small script are inline, and the
figures and clips are referenced by their relative paths beside the page, not embedded. They are files of
the folder already: embedding them would store every picture twice (base64 in the page, a third larger) and
make the page as heavy as all of them, while a link keeps it near 100 kB; the page travels with its
folder, as the summary's links do.
"""

from __future__ import annotations

import html
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from baselines.registry import method_label
from lkbench import __version__
from lkbench.atomic import write_with
from lkbench.claims import checks_from_frame
from lkbench.clips import make_clips, read_clips
from lkbench.compare import FIGURES, RECORD, RECORD_FORMAT
from lkbench.errors import InputError
from lkbench.levels import driven_on_note
from lkbench.run_folder import RunInputError, read_json_file
from lkbench.setting_effect import EFFECT_METRICS
from lkbench.tables import DRIVING_QUALITY_METRICS, MATRIX_METRICS, TABLE_METRICS, interval_cell, signed
from lkbench.termination import FAILURES, EndReason

__all__ = ["PAGE", "ReportInputError", "read_record", "build_page", "write_report"]

PAGE = "index.html"
"""The page's name in the comparison folder."""

_METRICS = {**TABLE_METRICS, **DRIVING_QUALITY_METRICS, **EFFECT_METRICS}
_FORMATS = {
    **{key: fmt for key, (_, fmt) in _METRICS.items()},
    **{str(reason): "{:.2f}" for reason in EndReason},  # the share of trials each ended
}
_HEADINGS = {
    **MATRIX_METRICS,
    **{key: heading for key, (heading, _) in _METRICS.items()},
    **{str(reason): f"{reason} (failure)" for reason in FAILURES},
    "method": "Method",
    "seeds": "Seeds",
    "trials": "Trials",
    "steps_trained": "Training steps",
    "train_levels": "Training levels",
    "base_method": "Method (every count of levels)",
    "gap_seeds": "Seeds (gap)",
    "trials_training": "Trials (training levels)",
    "trials_test": "Trials (test levels)",
    "one_scenario": "Trained on instead",
    "seeds_family": "Seeds (family)",
    "seeds_one": "Seeds (one scenario)",
    "with_setting": "With the setting",
    "seeds_without": "Seeds (without)",
    "seeds_with": "Seeds (with)",
}
_PARTS = {
    "training": "training levels",
    "test": "test levels",
    "gap": "gap",
    "one": "trained on one scenario",
    "family": "trained on the family",
    "without": "without the setting",
    "with": "with it",
    "difference": "difference",
    "verdict": "verdict",
}
"""The parts of a table that shows a metric several times (``rmse_m_test``, ``rmse_m_gap``): suffix -> heading."""
_SIGNED_PARTS = ("gap", "difference")
_HIDDEN_COLUMNS = ("source", "trained_on", "family", "levels")
"""Columns the page does not show: a row's source is in its method's label, the training scenario (or family) and
the levels driven in the section."""


class ReportInputError(InputError):
    """A folder that is not a comparison this lkbench can show, or one whose files are damaged (exit 2)."""


@dataclass(frozen=True)
class _Section:
    """A part of a training scenario's page: the tables (CSV stems) and figures (PNG stems) it shows."""

    anchor: str
    short: str
    """Its link in the page's bar."""
    title: str
    intro: str
    tables: tuple[str, ...] = ()
    figures: tuple[str, ...] = ()
    by_scenario: bool = False
    """Each table split into one per scenario driven on."""
    folded: bool = False
    """Tables folded away under their figures (long ones that the figures already show)."""


_SECTIONS = (
    _Section(
        "table",
        "table",
        "The comparison table",
        "Mean over seeds [95 % interval: a two-level bootstrap over seeds and, within each, trials]. The paper's "
        "rows are its own figures (its simulator, its budget), not measured here.",
        ("table",),
    ),
    _Section(
        "safety",
        "safety",
        "Safety and steering",
        "How often the trials collide, depart and fail, and how each method steers, over the evaluation trials.",
        figures=("safety", "steering"),
    ),
    _Section(
        "training",
        "training",
        "During training",
        "Training curves (mean over seeds of the last 5 episodes, band: range over seeds), what the learners were "
        "paid for term by term, and each checkpoint's deterministic policy on the first trials (mean over seeds, 95 % "
        "interval over seeds).",
        ("sample_efficiency",),
        (
            "training_curves",
            "pid_ablation",
            "reward_ablation",
            "captioner_ablation",
            "reward_terms",
            "sample_efficiency",
        ),
        folded=True,
    ),
    _Section(
        "driving-quality",
        "driving quality",
        "Driving quality",
        "How smoothly each method steers (lower is smoother) and how closely it follows the car ahead: mean over "
        "seeds [95 % interval].",
        ("driving_quality",),
        ("driving_quality",),
    ),
    _Section(
        "generalisation",
        "generalisation",
        "Generalisation: the same models on other scenarios",
        "One table per scenario driven on, with the sensing, reward and termination the models trained with: mean "
        "over seeds [95 % interval].",
        ("generalisation",),
        ("generalisation",),
        by_scenario=True,
    ),
    _Section(
        "levels",
        "unseen levels",
        "Generalisation to unseen levels",
        "On a scenario family: each method on the levels it trained on and on the test levels, the gap (test minus "
        "training), and the test levels by lighting x weather x marking wear.",
        ("generalisation_gap", "conditions"),
        ("training_levels", "conditions"),
    ),
    _Section(
        "against-one",
        "against one scenario",
        "Trained on the family against trained on one scenario",
        "Each learned method trained on the family beside the same method trained on one scenario, on the "
        "scenarios both were driven on: mean over seeds [95 % interval], the difference (family minus one "
        "scenario) with its interval, and whether training on the family did better, worse or not separably.",
        ("family_against_one",),
        by_scenario=True,
    ),
    _Section(
        "setting-effect",
        "settings",
        "With a setting against without it",
        "Each method learned with a setting (CAPS, the headway reward, a captioner) beside itself learned without "
        "it, on the scenarios both were driven on: mean over seeds [95 % interval], the difference (with minus "
        "without) with its interval, and whether the setting did better, worse or not separably.",
        ("setting_effect",),
        by_scenario=True,
    ),
    _Section(
        "end-reasons",
        "end reasons",
        "How the trials end",
        "The share of trials each end reason ended, mean over seeds; the failure rate with its 95 % interval.",
        ("end_reasons",),
        by_scenario=True,
    ),
)
_CAPTIONS = {
    **{name: what for name, (_, what) in FIGURES.items()},
    "sample_efficiency": "each checkpoint's deterministic policy against training steps",
    "reward_terms": "each reward term (per-step mean, unweighted) and the failures during training",
    "safety": "collision, departure and failure rates and completion, with 95 % intervals",
    "steering": "the steering angle during the evaluation trials",
    "driving_quality": "steering smoothness and following the car ahead, beside pid",
    "generalisation": "each method on each scenario driven on (mean over seeds)",
    "training_levels": "the test levels against the number of training levels",
    "conditions": "the test levels' failure rate by condition",
}
_VERDICT_CLASS = {"holds": "holds", "reversed": "reversed", "not separated": "open", "not measured": "none"}

_STYLE = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0;color:#1d2127;background:#fafafa}
main{max-width:1240px;margin:0 auto;padding:8px 24px 48px}
header{background:#1d2533;color:#eef1f5;padding:18px 24px}
header h1{margin:0 0 4px;font-size:1.5em}header p{margin:2px 0;max-width:1190px}
header code{color:#fff;background:#334}
nav{background:#e8ecf2;padding:8px 24px;position:sticky;top:0;z-index:1;border-bottom:1px solid #cdd3dc}
nav a{margin-right:14px;color:#234;text-decoration:none;white-space:nowrap}nav a:hover{text-decoration:underline}
h2{margin:32px 0 8px;border-bottom:2px solid #cdd3dc;padding-bottom:4px}h3{margin:24px 0 6px}h4{margin:14px 0 4px}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.92em;background:#eef0f3;padding:1px 4px}
pre{padding:8px;overflow-x:auto;max-height:420px}
.scroll{overflow-x:auto;margin:6px 0 10px}
table{border-collapse:collapse;background:#fff;font-size:.9em}
th,td{border:1px solid #d6dbe2;padding:3px 8px;text-align:right;white-space:nowrap}
th{background:#eef1f5;position:relative}td:first-child,th:first-child{text-align:left}
td.text{text-align:left;white-space:normal;min-width:12em}
table.sortable th{cursor:pointer;user-select:none;padding-right:18px}
table.sortable th:after{content:"\\2195";position:absolute;right:4px;color:#9aa3ad;font-size:.8em}
table.sortable th[aria-sort=ascending]:after{content:"\\25B2";color:#234}
table.sortable th[aria-sort=descending]:after{content:"\\25BC";color:#234}
tr.paper td{color:#5b6470;font-style:italic;background:#f6f6f2}
.verdict{font-weight:600;padding:1px 8px;border-radius:9px;display:inline-block}
.holds{background:#d5f0da;color:#14532d}.reversed{background:#f9d6d5;color:#7f1d1d}
.open{background:#e6e8ec;color:#374151}.none{background:#fff;color:#6b7280;border:1px dashed #9ca3af}
.tally{margin:6px 0}.tally .verdict{margin-right:6px}
figure{margin:10px 0 18px}figure img{max-width:100%;border:1px solid #d6dbe2;background:#fff}
figcaption{color:#4b5563;font-size:.9em}
.clips{display:flex;flex-wrap:wrap;gap:18px}.clips figure{margin:0;max-width:560px}
.clips video{width:100%;max-width:560px;background:#000}
.figures{display:grid;grid-template-columns:repeat(auto-fill,minmax(540px,1fr));gap:0 18px}
.failed{outline:3px solid #b91c1c}.broken{color:#b91c1c;font-weight:600}
.muted{color:#6b7280}
"""

# Sorting by a click on a heading; a figure or clip that does not load is marked on the page and logged as
# a console error (the browser test reads both), one that does is marked loaded.
_SCRIPT = """
(function () {
  function mark(event, state) {
    var el = event.target;
    if (!el || (el.tagName !== "IMG" && el.tagName !== "VIDEO") || el.dataset.state) return;
    el.dataset.state = state;
    if (state !== "failed") return;
    el.classList.add("failed");
    var note = document.createElement("p");
    note.className = "broken";
    note.textContent = el.getAttribute("src") + " did not load";
    el.insertAdjacentElement("afterend", note);
    console.error("lkbench report: " + el.getAttribute("src") + " did not load");
  }
  document.addEventListener("load", function (e) { mark(e, "loaded"); }, true);
  document.addEventListener("loadedmetadata", function (e) { mark(e, "loaded"); }, true);
  document.addEventListener("error", function (e) { mark(e, "failed"); }, true);

  function key(cell) {
    var text = cell.dataset.sort !== undefined ? cell.dataset.sort : cell.textContent.trim();
    var number = parseFloat(text);
    return { empty: text === "" || text === "-", number: isFinite(number) ? number : null, text: text };
  }
  function sortBy(th) {
    var table = th.closest("table"), body = table.tBodies[0], column = th.cellIndex;
    var ascending = th.getAttribute("aria-sort") !== "ascending";
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (c) { c.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = key(a.cells[column]), y = key(b.cells[column]);
      if (x.empty || y.empty) return x.empty - y.empty;  // no value: last, either way
      var order = x.number !== null && y.number !== null ? x.number - y.number : x.text.localeCompare(y.text);
      return ascending ? order : -order;
    });
    rows.forEach(function (row) { body.appendChild(row); });
  }
  document.addEventListener("DOMContentLoaded", function () {
    document.querySelectorAll("table.sortable th").forEach(function (th) {
      th.title = "sort by this column";
      th.tabIndex = 0;
      th.addEventListener("click", function () { sortBy(th); });
      th.addEventListener("keydown", function (e) { if (e.key === "Enter") sortBy(th); });
    });
  });
})();
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _code(text: str) -> str:
    return f"<code>{_e(text)}</code>"


def read_record(folder: Path) -> dict[str, Any]:
    """The record ``compare`` wrote into ``folder``, checked: the format, and every file it names is there.

    :raises ReportInputError: not a folder, no record (not a comparison, or one made by an lkbench before the
        record), another format, or a file the record names missing.
    """
    folder = Path(folder)
    remake = f"remake it: lkbench compare RUNS --out {folder}"
    if not folder.is_dir():
        raise ReportInputError(f"{folder}: no such folder (allowed: a folder lkbench compare wrote)")
    path = folder / RECORD
    if not path.is_file():
        raise ReportInputError(
            f"{folder}: not a comparison: no {RECORD} (allowed: a folder lkbench compare wrote; {remake})"
        )
    try:
        record = read_json_file(path)
    except RunInputError as exc:
        raise ReportInputError(str(exc)) from None
    if record.get("format") != RECORD_FORMAT:
        raise ReportInputError(f"{path}: format {record.get('format')!r} (allowed: {RECORD_FORMAT}; {remake})")
    missing = [name for name in record.get("files", []) if not (folder / name).is_file()]
    if missing:
        raise ReportInputError(
            f"{folder}: {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''} missing, which {RECORD} "
            f"names (allowed: the folder as lkbench compare wrote it; {remake})"
        )
    return record


def _metric_part(key: str) -> tuple[str, str]:
    """A column's metric and its part (``rmse_m_gap`` -> ``rmse_m``, ``gap``); the column and ``""`` otherwise."""
    metric, _, part = key.rpartition("_")
    return (metric, part) if metric in _FORMATS and part in _PARTS else (key, "")


def _column_heading(key: str) -> str:
    if key.endswith("_iqm"):
        return f"IQM {_column_heading(key.removesuffix('_iqm'))}"
    metric, part = _metric_part(key)
    if part:
        return f"{_HEADINGS[metric]}, {_PARTS[part]}"
    return _HEADINGS.get(key, key.replace("_", " "))


def _shown_columns(frame: pd.DataFrame) -> list[tuple[str, bool]]:
    """The columns a table shows, each with whether it has an interval (``KEY_low``, ``KEY_high``). The
    IQM of the RMSE is shown, as the summary does; every other IQM stays in the CSV."""
    columns = set(frame.columns)
    shown = []
    for key in frame.columns:
        base = key.rsplit("_", 1)[0]
        if key in _HIDDEN_COLUMNS or (key.endswith(("_low", "_high")) and base in columns):
            continue
        if key.endswith("_iqm") and key != "rmse_m_iqm":
            continue
        shown.append((key, f"{key}_low" in columns))
    return shown


def _cell(row: pd.Series, key: str, interval: bool) -> str:
    value = row[key]
    if key == "method":
        return f'<td class="text">{_e(method_label(str(value)))}</td>'
    if isinstance(value, str):
        return f'<td class="text">{_e(value)}</td>'
    if value is None or pd.isna(value):
        return '<td data-sort="">-</td>'
    number = float(value)
    metric, part = _metric_part(key.removesuffix("_iqm"))
    fmt = _FORMATS.get(metric, "{:.3g}")
    if part in _SIGNED_PARTS:
        fmt = signed(fmt)
    if number.is_integer() and metric not in _FORMATS and not key.endswith("_iqm"):
        text = str(int(number))  # counts (seeds, trials, steps) read back as floats where a row has none
    elif interval:
        text = interval_cell(row, key.removesuffix("_iqm"), fmt, "_iqm" if key.endswith("_iqm") else "")
    else:
        text = fmt.format(number)
    return f'<td data-sort="{number!r}">{_e(text)}</td>'


def _sortable(headings: Sequence[str], rows: Sequence[str], caption: str = "") -> str:
    """A table that sorts by a click on a heading: ``rows`` are ``<tr>`` elements, in the order first shown."""
    head = "".join(f"<th>{_e(heading)}</th>" for heading in headings)
    title = f"<caption>{_e(caption)}</caption>" if caption else ""
    return (
        f'<div class="scroll"><table class="sortable">{title}<thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table></div>"
    )


def _table(frame: pd.DataFrame, caption: str = "") -> str:
    """``frame`` (a CSV compare wrote) as a sortable table: ``mean [low, high]`` where it has an interval."""
    columns = _shown_columns(frame)
    rows = []
    for _, row in frame.iterrows():
        paper = ' class="paper"' if row.get("source") == "paper" else ""
        rows.append(f"<tr{paper}>" + "".join(_cell(row, key, interval) for key, interval in columns) + "</tr>")
    return _sortable([_column_heading(key) for key, _ in columns], rows, caption)


def _figure(name: str, caption: str) -> str:
    return (
        f'<figure><a href="{_e(name)}"><img src="{_e(name)}" alt="{_e(caption)}" loading="eager"></a>'
        f"<figcaption>{_e(name)}: {_e(caption)}</figcaption></figure>"
    )


def _files(names: Sequence[str]) -> str:
    return "Files: " + ", ".join(f'<a href="{_e(name)}">{_e(name)}</a>' for name in names) + "."


def _claims(folder: Path, trained_on: str, files: Sequence[str]) -> str:
    name = f"claims_{trained_on}.csv"
    if name not in files:
        return ""
    checks = checks_from_frame(pd.read_csv(folder / name))
    tally: dict[str, int] = {}
    for check in checks:
        tally[check.verdict] = tally.get(check.verdict, 0) + 1
    badges = " ".join(
        f'<span class="verdict {_VERDICT_CLASS[verdict]}">{count} {_e(verdict)}</span>'
        for verdict, count in tally.items()
    )
    rows = []
    for check in checks:
        measured = check.verdict != "not measured"
        iqm = check.iqm_verdict
        iqm_badge = f'<span class="verdict {_VERDICT_CLASS[iqm]}">{_e(iqm)}</span>' if iqm else "-"
        rows.append(
            "<tr>"
            f'<td class="text">{_e(check.claim.name)}</td><td class="text">{_e(check.claim.paper)}</td>'
            f'<td class="text">{_e(check.shown_means) if measured else "-"}</td>'
            f'<td data-sort="{check.difference!r}">{_e(check.shown_difference) if measured else "-"}</td>'
            f"<td>{f'{check.seeds[0]} / {check.seeds[1]}' if measured else '-'}</td>"
            f'<td><span class="verdict {_VERDICT_CLASS[check.verdict]}">{_e(check.verdict)}</span></td>'
            f'<td data-sort="{check.iqm_difference!r}">{_e(check.shown_iqm_difference)}</td>'
            f"<td>{iqm_badge}</td>"
            "</tr>"
        )
    headings = (
        "finding",
        "the paper says",
        "measured here",
        "difference [95 % interval]",
        "seeds",
        "verdict",
        "IQM difference [95 % interval]",
        "IQM verdict",
    )
    return (
        f'<h3 id="{_e(trained_on)}-claims">The paper\'s findings</h3>'
        "<p>Each: the paper's worse method's mean minus its better one's (positive: the paper's direction), with a "
        "95 % interval from the two groups' bootstrap replicates. <em>holds</em>: the interval is above 0; "
        "<em>reversed</em>: below 0; <em>not separated</em>: it holds 0. The IQM columns run the same test on the "
        "interquartile means over seeds: a check that one outlying seed does not carry the verdict.</p>"
        f'<p class="tally">{badges}</p>{_sortable(headings, rows)}'
        f"<p>{_files([name, f'claims_{trained_on}.md'])}</p>"
    )


def _clips(clips: dict[str, Any] | None, trained_on: str) -> str:
    if clips is None:
        return ""
    mine = [clip for clip in clips["clips"] if clip["trained_on"] == trained_on]
    skipped = [item for item in clips["skipped"] if item["trained_on"] == trained_on]
    if not mine and not skipped:
        return ""
    parts = [
        f'<h3 id="{_e(trained_on)}-clips">Each method beside pid on trial 0</h3>',
        f"<p>Trial 0 of the protocol (reset seed {clips['eval_seed']}), driven again with the camera recorded: the "
        "method on the left, pid on the right, the same road and traffic. A drive that ends first holds its last "
        f"frame, its end reason written on it. Made by {_code(shlex.join(clips['command']))}.</p>",
        '<div class="clips">',
    ]
    for clip in mine:
        left, right = clip["left"], clip["right"]
        repeats = {
            True: "the drive its evaluation logged as trial 0",
            False: "not the drive its evaluation logged (another kind of CPU: see the note below)",
            None: "no evaluation log to hold it against",
        }
        parts.append(
            f'<figure><video src="{_e(clip["file"])}#t=0.1" controls muted loop playsinline preload="auto"></video>'
            f"<figcaption><b>{_e(clip['label'])}</b>, seed {clip['seed']} ({_e(clip['driver'])}): "
            f"{_e(left['end_reason'])} after {left['duration_s']:.1f} s, RMSE {left['rmse_m']:.3f} m; "
            f"pid: {_e(right['end_reason'])} after {right['duration_s']:.1f} s, RMSE {right['rmse_m']:.3f} m. "
            f"The method's drive is {repeats[left['repeats_log']]}. "
            f'<a href="{_e(clip["file"])}">{_e(Path(clip["file"]).name)}</a>, {clip["bytes"] / 1e6:.1f} MB.'
            "</figcaption></figure>"
        )
    parts.append("</div>")
    if any(clip["left"]["repeats_log"] is False for clip in mine):
        parts.append(
            '<p class="muted">A learner driven on another kind of CPU than it was evaluated on can drift from its '
            "logged drive: torch's kernels of another instruction set change the actions' last bits and the closed "
            "loop grows that.</p>"
        )
    if skipped:
        parts.append(
            "<p>No clip: " + "; ".join(f"{_e(item['label'])} ({_e(item['reason'])})" for item in skipped) + ".</p>"
        )
    return "".join(parts)


def _section(folder: Path, trained_on: str, files: Sequence[str], section: _Section, placed: set[str]) -> str:
    tables = [name for stem in section.tables if (name := f"{stem}_{trained_on}.csv") in files]
    figures = [name for stem in section.figures if (name := f"{stem}_{trained_on}.png") in files]
    if not tables and not figures:
        return ""
    placed.update(tables, figures)
    parts = [f'<h3 id="{_e(trained_on)}-{section.anchor}">{_e(section.title)}</h3>', f"<p>{_e(section.intro)}</p>"]
    rendered = []
    for name in tables:
        frame = pd.read_csv(folder / name)
        if section.by_scenario and "scenario" in frame.columns:
            driven_on = [str(scenario) for scenario in frame["scenario"].unique()]
            for scenario, part in frame.groupby("scenario", sort=False):
                shown = driven_on_note(str(scenario), trained_on, driven_on)
                rendered.append(f"<h4>Driven on {_code(str(scenario))} ({shown})</h4>")
                rendered.append(_table(part.drop(columns="scenario")))
        else:
            rendered.append(_table(frame))
        stem = name.removesuffix(".csv")
        beside = [other for other in files if other in (name, f"{stem}.md", f"{stem}.tex")]
        rendered.append(f"<p>{_files(beside)}</p>")
    figures_html = [_figure(name, _CAPTIONS.get(name.removesuffix(f"_{trained_on}.png"), "")) for name in figures]
    grid = [f'<div class="figures">{"".join(figures_html)}</div>'] if figures_html else []
    if section.folded:
        parts += grid + ["<details><summary>The numbers</summary>", *rendered, "</details>"]
    else:
        parts += rendered + grid
    return "".join(parts)


def _protocol(record: dict[str, Any]) -> str:
    rows = []
    for g in record["groups"]:
        steps = "outside policy" if g["outside"] else (g["steps_trained"] or "no training")
        last_seed = g["eval_seed_base"] + g["trials"] - 1
        rows.append(
            f'<tr><td class="text">{_e(g["label"])}</td><td class="text">{_e(g["trained_on"])}</td>'
            f'<td class="text">{_e(g["scenario"])}</td><td class="text">{_e(g["budget"])}</td>'
            f'<td data-sort="{g["steps_trained"]}">{_e(steps)}</td><td>{_e(", ".join(map(str, g["seeds"])))}</td>'
            f"<td>{g['trials']}</td><td>{g['eval_seed_base']}..{last_seed}</td></tr>"
        )
    headings = ("Method", "Trained on", "Driven on", "Budget", "Training steps", "Seeds", "Trials", "Trial seeds")
    return _sortable(headings, rows)


def _wall_times(record: dict[str, Any]) -> str:
    def seconds(value: float | None) -> str:
        return '<td data-sort="">-</td>' if value is None else f'<td data-sort="{value!r}">{value:.0f}</td>'

    rows = [
        f'<tr><td class="text">{_e(method_label(row["method"]))}</td><td>{row["runs"]}</td><td>{row["timed"]}</td>'
        + "".join(seconds(row[key]) for key in ("mean_s", "mean_other_s", "total_s"))
        + "</tr>"
        for row in record["wall_time"]["rows"]
    ]
    headings = ("Method", "Runs", "Timed", "Mean s per run: train + evaluation", "Mean s: other scenarios", "Total s")
    untimed = record["wall_time"]["untimed"]
    note = f"<p>{untimed} run(s) not timed: an older lkbench resumed them and kept only their last part's time.</p>"
    return _sortable(headings, rows) + (note if untimed else "")


def _machines(machines: dict[str, Any]) -> str:
    items = "".join(f"<li>{_e(name)}: {n} run(s)</li>" for name, n in machines["runs_on"].items())
    notes = [
        (machines["moved"], "worked on more than one machine"),
        (machines["perhaps_moved"], "resumed after a part whose record names no CPU model: moved or not, unknown"),
        (machines["first_part_only"], "resumed by an older lkbench: only their first part's machine is recorded"),
    ]
    extra = "".join(f"<p>{n} run(s) {_e(what)}.</p>" for n, what in notes if n)
    return (
        "<p>The machines the runs worked on (fp32 runs repeat bit for bit only on the same kind of CPU):</p>"
        f"<ul>{items}</ul>{extra}"
    )


def _provenance(record: dict[str, Any], folder: Path, clips: dict[str, Any] | None) -> str:
    made_by = shlex.join(record["command"])
    page = f"lkbench report {shlex.quote(str(folder))}"
    left = record["left_out"]
    left_html = (
        "<ul>" + "".join(f"<li>{_code(item['what'])}: {_e(item['reason'])}</li>" for item in left) + "</ul>"
        if left
        else "<p>Nothing: every evaluation found was used.</p>"
    )
    remake = [
        f"<li>the comparison (tables, figures, record): {_code(made_by)}</li>",
        f"<li>this page, from the folder's files: {_code(page)}</li>",
    ]
    if clips is not None:
        remake.append(f"<li>the clips and this page: {_code(shlex.join(clips['command']))}</li>")
    return (
        '<h2 id="provenance">How this was made</h2>'
        f"<p>Compared by lkbench {_e(record['lkbench'])} on {_e(record['made'])} from {record['run_folders']} "
        f"finished run folders; this page by lkbench {_e(__version__)}.</p>"
        f"<h3>Remake</h3><ul>{''.join(remake)}</ul>"
        + f"<h3>Every group compared</h3><details><summary>{len(record['groups'])} groups: method, scenarios, "
        "budget, seeds, trials</summary>"
        + _protocol(record)
        + "</details>"
        + "<h3>Left out</h3>"
        + left_html
        + "<h3>Wall time</h3><p>Over every part of a run that was stopped and resumed; the means and totals are "
        "those of the timed runs.</p>"
        + _wall_times(record)
        + _machines(record["machines"])
        + f"<h3>Commands that rerun these runs</h3><details><summary>{len(record['commands'])} commands, each as "
        "recorded, with the precision pinned where <code>auto</code> chose it</summary><pre>"
        + _e("\n".join(record["commands"]))
        + "</pre></details>"
        + f"<h3>Files</h3><p>{_files(record['files'])}</p>"
    )


def build_page(folder: Path, record: dict[str, Any], clips: dict[str, Any] | None) -> str:
    """The comparison in ``folder`` as one HTML page (text), from its ``record`` and files.

    :param folder: the comparison folder as given (the page's links are relative to it; ``lkbench report
        FOLDER`` is shown as the way to remake the page).
    :param record: its record (:func:`read_record`).
    :param clips: its clips' record (:func:`lkbench.clips.read_clips`), or None where it has none.
    """
    files = record["files"]
    scenarios = list(dict.fromkeys(g["trained_on"] for g in record["groups"]))
    body, nav = [], []
    for trained_on in scenarios:
        home = [g for g in record["groups"] if g["trained_on"] == trained_on and g["scenario"] == trained_on]
        placed: set[str] = set()
        parts = [
            f'<h2 id="{_e(trained_on)}">Trained on {_code(trained_on)}</h2>',
            "<p>" + ", ".join(f"{_e(g['label'])} ({len(g['seeds'])} seeds)" for g in home) + "</p>" if home else "",
        ]
        first, *rest = _SECTIONS
        pieces = [
            (first.anchor, first.short, _section(folder, trained_on, files, first, placed)),
            ("claims", "findings", _claims(folder, trained_on, files)),
            ("clips", "clips", _clips(clips, trained_on)),
            *((s.anchor, s.short, _section(folder, trained_on, files, s, placed)) for s in rest),
        ]
        placed.update(name for name in files if name.startswith(f"claims_{trained_on}."))
        other_figures = [n for n in files if n.endswith(f"_{trained_on}.png") and n not in placed]
        other_tables = [n for n in files if n.endswith(f"_{trained_on}.csv") and n not in placed]
        if other_figures or other_tables:
            more = [f'<h3 id="{_e(trained_on)}-more">More</h3>']
            more += [_table(pd.read_csv(folder / name), name) for name in other_tables]
            more += [_figure(name, "") for name in other_figures]
            pieces.append(("more", "more", "".join(more)))
        parts += [piece for _, _, piece in pieces]
        nav.append(f'<a href="#{_e(trained_on)}"><b>{_e(trained_on)}</b></a>')
        nav += [f'<a href="#{_e(trained_on)}-{anchor}">{_e(short)}</a>' for anchor, short, piece in pieces if piece]
        body.append("".join(parts))
    nav.append('<a href="#provenance">how this was made</a>')
    title = f"lkbench comparison: {', '.join(scenarios)}"
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, '
        f'initial-scale=1"><title>{_e(title)}</title><style>{_STYLE}</style><script>{_SCRIPT}</script></head><body>'
        f"<header><h1>{_e(title)}</h1><p>Made by {_code(shlex.join(record['command']))} on {_e(record['made'])} from "
        f"{record['run_folders']} finished run folders. Click a column's heading to sort a table; "
        f'<a style="color:#cfe0ff" href="summary.md">summary.md</a> holds the same in Markdown.</p></header>'
        f"<nav>{''.join(nav)}</nav><main>{''.join(body)}{_provenance(record, folder, clips)}</main>"
        "</body></html>\n"
    )


def write_report(folder: Path, clips: bool = False, replace: bool = False, command: Sequence[str] = ()) -> Path:
    """Write the page of the comparison in ``folder`` (``index.html``, replaced: it is a view of the folder);
    with ``clips`` first each method's trial 0 beside pid's (:func:`lkbench.clips.make_clips`).

    :param folder: a folder ``lkbench compare`` wrote.
    :param clips: make the clips (``DIR/clips/``); without, the page shows those already made.
    :param replace: make the clips again where they are already there.
    :param command: the command that asked for the clips, recorded with them as the way to make them again.
    :return: the page's path.
    :raises ReportInputError: ``folder`` is not a comparison (see :func:`read_record`).
    """
    folder = Path(folder)
    record = read_record(folder)
    made = make_clips(folder, record, replace, command) if clips else read_clips(folder)
    page = build_page(folder, record, made)
    return write_with(folder / PAGE, lambda tmp: tmp.write_text(page, encoding="utf-8"))
