"""``lkbench show``, ``lkbench compare``, ``lkbench report`` and ``lkbench compact``: finished run folders side
by side, their comparison (tables, figures, findings), its page, and the folders reduced to what it reads."""

from __future__ import annotations

import argparse
from pathlib import Path

from lkbench.aggregate import find_run_folders
from lkbench.atomic import json_text
from lkbench.cli.common import UsageError, command_line
from lkbench.compare import compare, metrics_table
from lkbench.evaluation_logs import compact_run
from lkbench.report import write_report

__all__ = ["OPTIONS"]


def _cmd_show(args) -> int:
    try:
        print(metrics_table([Path(d) for d in args.runs]))
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _cmd_report(args) -> int:
    if args.replace and not args.clips:
        raise UsageError("--replace: only with --clips (the page itself is always made again)")
    page = write_report(Path(args.dir), clips=args.clips, replace=args.replace, command=command_line())
    print(f"wrote {page} (open it in a browser: {page.resolve().as_uri()})")
    return 0


def _cmd_compare(args) -> int:
    report = compare([Path(d) for d in args.runs], Path(args.out), command=command_line())
    if args.json:
        print(json_text(report.summary()))
        return 0
    for agg in report.aggregates:
        g = agg.group
        where = g.scenario if g.scenario == g.trained_on else f"{g.trained_on} -> {g.scenario}"
        print(
            f"grouped {g.method} on {where}: seeds {g.seeds}, rmse_m {agg.mean['rmse_m']:.3f} "
            f"[{agg.ci95['rmse_m'][0]:.3f}, {agg.ci95['rmse_m'][1]:.3f}]"
        )
    for trained_on, checks in report.claims.items():
        for c in checks:
            if c.verdict != "not measured":
                print(
                    f"finding on {trained_on}: {c.claim.better} < {c.claim.worse} in {c.claim.metric} "
                    f"({c.claim.name}): {c.verdict}, difference {c.shown_difference}"
                    + (f"; IQM {c.iqm_verdict}, {c.shown_iqm_difference}" if c.iqm_verdict else "")
                )
    for item in report.left_out:
        print(f"left out {item.what}: {item.reason}")
    print(f"wrote {len(report.written)} files to {report.out} (start with {report.out / 'summary.md'})")
    return 0


def _megabytes(size_bytes: int) -> str:
    return f"{size_bytes / 1e6:.2f} MB"


def _cmd_compact(args) -> int:
    folders, left_out = find_run_folders([Path(d) for d in args.runs])
    before = after = 0
    for folder in folders:
        done = compact_run(folder)
        before, after = before + done.bytes_before, after + done.bytes_after
        removed = f", {len(done.removed)} step logs removed" if done.removed else ""
        print(f"{folder}: logs {_megabytes(done.bytes_before)} -> {_megabytes(done.bytes_after)}{removed}")
        for why in done.unchanged:
            print(f"  kept as it was: {why}")
    for item in left_out:
        print(f"left as it is {item.what}: {item.reason}")
    print(f"{len(folders)} run folders compacted: logs {_megabytes(before)} -> {_megabytes(after)}")
    return 0


def _show_options(show: argparse.ArgumentParser) -> None:
    show.add_argument("runs", nargs="+", metavar="DIR")
    show.set_defaults(func=_cmd_show)


def _compare_options(comparison: argparse.ArgumentParser) -> None:
    comparison.add_argument("runs", nargs="+", metavar="DIR", help="run folders, or folders that hold them")
    comparison.add_argument("--out", required=True, metavar="DIR")
    comparison.add_argument("--json", action="store_true", help="print one JSON object of the groups and files")
    comparison.set_defaults(func=_cmd_compare)


def _report_options(report: argparse.ArgumentParser) -> None:
    report.add_argument("dir", metavar="DIR", help="a folder lkbench compare wrote")
    report.add_argument(
        "--clips", action="store_true", help="first drive each method's trial 0 beside pid's (DIR/clips/, minutes)"
    )
    report.add_argument("--replace", action="store_true", help="with --clips: make the clips again")
    report.set_defaults(func=_cmd_report)


def _compact_options(compact: argparse.ArgumentParser) -> None:
    compact.add_argument("runs", nargs="+", metavar="DIR", help="run folders, or folders that hold them")
    compact.set_defaults(func=_cmd_compact)


OPTIONS = {"show": _show_options, "compare": _compare_options, "report": _report_options, "compact": _compact_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
