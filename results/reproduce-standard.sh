#!/usr/bin/env bash
# The reference comparison (results/standard): the six learned methods x training seeds 0-4 and pid on
# curved-traffic at the standard budget (100,000 steps, 64 px camera), 100 evaluation trials each, every
# checkpoint's deterministic policy on 20 trials (the sample-efficiency figure), and 20 trials each on
# night-rain, fog-worn-markings and dense-traffic; two runs at a time, one torch thread each; then
# `lkbench compare`. It takes hours (about 25 minutes per run on 2 cores, two at a time).
# Rerunnable: finished runs are skipped, interrupted ones resume from their last checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
RUNS=${RUNS:-runs/standard-comparison}
COMMON=(--scenarios curved-traffic --budget standard --trials 100
        --eval-scenarios night-rain,fog-worn-markings,dense-traffic --eval-trials 20
        --out "$RUNS" --workers 2 --no-compare)
"$LKBENCH" sweep --methods pid --seeds 0 "${COMMON[@]}"
for seed in 0 1 2 3 4; do  # seed by seed: every method has its first seeds early, for a partial compare
  "$LKBENCH" sweep --methods blip-fuseppo,ppo-pid,ppo,blip-fuseppo-linear,vl-safe,ddpg --seeds "$seed" "${COMMON[@]}"
done
"$LKBENCH" compare "$RUNS" --out results/standard
