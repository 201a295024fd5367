#!/usr/bin/env bash
# The reference comparison (results/standard): the six learned methods x training seeds 0-4 and pid on
# curved-traffic at the standard budget (100,000 steps, 64 px camera), 100 evaluation trials each, every
# checkpoint's deterministic policy on 20 trials (the sample-efficiency figure), and 20 trials each on
# night-rain, fog-worn-markings and dense-traffic; WORKERS runs at a time (default 2), one torch thread
# each; then `lkbench compare`. It takes hours: on a 2-core Xeon with AMX (bf16) a PPO-family run took
# 35 minutes (training, checkpoint and other-scenario evaluations) beside a second run, a DDPG run about
# an hour; on a 2-core Xeon without bf16 (fp32) a PPO-family run trains at ~14 steps/s beside a DDPG
# run, about 2.5 hours with its evaluations.
# Rerunnable: finished runs are skipped, interrupted ones resume from their last checkpoint.
# The run folders live in results/standard/runs/ so that finished ones can be committed as the sweep
# goes: their models, checkpoints' models and TensorBoard logs are git-ignored (a few MB each); the
# configs, metrics, parquet logs and checkpoint evaluations that `lkbench compare` reads are kept.
# Beside them, blip-fuseppo with `semantic.captioner: learned` (captions from the camera frame, not from
# the simulator's truth) x seeds 0-4, in results/standard/runs-learned-captioner (its own folder: the
# run folders are named by method); `compare` shows it as "blip-fuseppo (captioner learned)".
# METHODS (comma-separated) limits the learned methods run, e.g. to add one later; LEARNED_CAPTIONER=0
# leaves the learned-captioner runs out.
set -euo pipefail
cd "$(dirname "$0")/.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
RUNS=${RUNS:-results/standard/runs}
LEARNED_RUNS=${LEARNED_RUNS:-results/standard/runs-learned-captioner}
METHODS=${METHODS:-blip-fuseppo,ppo-pid,ppo,blip-fuseppo-linear,vl-safe,ddpg}
COMMON=(--scenarios curved-traffic --budget standard --trials 100
        --eval-scenarios night-rain,fog-worn-markings,dense-traffic --eval-trials 20
        --workers "${WORKERS:-2}" --no-compare)
"$LKBENCH" sweep --methods pid --seeds 0 --out "$RUNS" "${COMMON[@]}"
for seed in 0 1 2 3 4; do  # seed by seed: every method has its first seeds early, for a partial compare
  if [ "${LEARNED_CAPTIONER:-1}" = 1 ]; then  # first: beside blip-fuseppo it answers "do words from the image help"
    "$LKBENCH" sweep --methods blip-fuseppo --seeds "$seed" --set scenario.semantic.captioner=learned \
      --out "$LEARNED_RUNS" "${COMMON[@]}"
  fi
  "$LKBENCH" sweep --methods "$METHODS" --seeds "$seed" --out "$RUNS" "${COMMON[@]}"
done
FOLDERS=("$RUNS")
[ -d "$LEARNED_RUNS" ] && FOLDERS+=("$LEARNED_RUNS")
"$LKBENCH" compare "${FOLDERS[@]}" --out results/standard
