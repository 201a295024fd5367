#!/usr/bin/env bash
# The first comparison (results/first-comparison): every learned method on curved-traffic at the quick
# budget with three training seeds, pid once (it does not train and the evaluation seeds are fixed, so
# its seeds are identical), 100 evaluation trials on curved-traffic and 20 each on night-rain and
# fog-worn-markings; two runs at a time, one torch thread each; then `lkbench compare`.
# Rerunnable: finished runs are skipped, interrupted ones resume. It was run with the defaults of its day
# (the paper's PPO table, lkbench's first DDPG); today it runs today's defaults (`lkbench methods --verbose`
# lists what changed), so its numbers will differ from the committed ones.
set -euo pipefail
cd "$(dirname "$0")/.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
RUNS=${RUNS:-runs/first-comparison}
"$LKBENCH" sweep results/first-comparison/sweep.yaml --out "$RUNS"
"$LKBENCH" sweep results/first-comparison/sweep-references.yaml --out "$RUNS"
"$LKBENCH" compare "$RUNS" --out results/first-comparison
