"""Tables across run folders (the start of ``lkbench compare``)."""

from __future__ import annotations

import json
from pathlib import Path

from lkbench.metrics import METRIC_KEYS
from lkbench.runner import require_complete

__all__ = ["read_run", "metrics_table"]


def read_run(folder: Path) -> dict:
    """The ``eval.json`` of a finished run folder; a folder that is not finished is refused."""
    require_complete(folder)
    return json.loads((Path(folder) / "eval.json").read_text())


def metrics_table(folders: list[Path]) -> str:
    """A Markdown table: one column per run (method, seed, budget), one row per contract metric."""
    runs = [read_run(folder) for folder in folders]
    header = ["metric"] + [f"{r['method']} (seed {r['seed']}, {r['budget']}, {r['steps_trained']} steps)" for r in runs]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key in METRIC_KEYS:
        cells = []
        for r in runs:
            value, ci = r[key], r.get("ci95", {}).get(key)
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            cells.append(f"{text} [{ci[0]:.3g}, {ci[1]:.3g}]" if ci else text)
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
