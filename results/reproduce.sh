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
COMMON=(--scenarios curved-traffic --budget quick --trials 100 --eval-scenarios night-rain,fog-worn-markings
        --eval-trials 20 --out "$RUNS" --workers 2 --no-compare)
"$LKBENCH" sweep --methods ddpg,blip-fuseppo,ppo-pid,ppo,blip-fuseppo-linear,vl-safe --seeds 0,1,2 "${COMMON[@]}"
"$LKBENCH" sweep --methods pid --seeds 0 "${COMMON[@]}"
"$LKBENCH" compare "$RUNS" --out results/first-comparison
