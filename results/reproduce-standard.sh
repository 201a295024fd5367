#!/usr/bin/env bash
# The reference comparison (results/standard), from its three sweep files (sweep.yaml, sweep-references.yaml,
# sweep-learned-captioner.yaml): the six learned methods x training seeds 0-4, pid and pid-sensors on
# curved-traffic at the standard budget (100,000 steps, 64 px camera), 100 evaluation trials each, every
# checkpoint's deterministic policy on 20 trials (the sample-efficiency figure), and 20 trials each on
# night-rain, fog-worn-markings and dense-traffic; WORKERS runs at a time (default 2), one torch thread
# each; then `lkbench compare`. It takes hours: on a 2-core Xeon without bf16 a PPO-family run trains
# at ~14 steps/s beside a DDPG run (~6 steps/s), about 2.5 hours with its evaluations (a DDPG run 4-5);
# on a 2-core AMD EPYC (fp32) at ~32 steps/s beside a DDPG run (~16 steps/s), about 1 h 10 min with
# its evaluations; on a slower 2-core AMD EPYC (2.0 GHz, AVX2 without AVX-512) at ~7 steps/s beside a
# DDPG run (~4 steps/s), about 4 hours (a DDPG run about 7); on a 2-core Xeon with AMX a PPO-family
# run took 35 minutes beside a second run in bf16, and fp32 trains ~1.6x slower there.
# Rerunnable: finished runs are skipped, interrupted ones resume from their last checkpoint or, when
# they were stopped with SIGTERM or Ctrl-C, from the resume point saved then (DDPG: with its replay buffer).
# The run folders live in results/standard/runs/ so that finished ones can be committed as the sweep
# goes, without their models (a few MB each): the TensorBoard logs are git-ignored, the models are not
# (an interrupted run resumes or is evaluated from them, also in a copy of the working tree without its
# ignored files) and are left out when a finished run is committed:
#   R=results/standard/runs/NAME; git add "$R" ":(exclude)$R/*.zip" ":(exclude)$R/*.pkl"
# The configs, metrics, parquet logs and checkpoint evaluations that `lkbench compare` reads are kept.
# Beside them, blip-fuseppo with `semantic.captioner: learned` (captions from the camera frame, not from
# the simulator's truth) x seeds 0-4, in results/standard/runs-learned-captioner (its own folder: the
# run folders are named by method); `compare` shows it as "blip-fuseppo (captioner learned)".
# The learners train in fp32 (`--set precision=fp32`) on every machine, so that all seeds share one
# precision: `precision: auto` would pick bf16 on a CPU with AMX and fp32 on one without. (fp32's last
# bits still differ between CPU kinds: `lkbench bench determinism`; the summary lists the machines.)
# METHODS (comma-separated) limits the learned methods run, e.g. to add one later; SEEDS (space-separated)
# the seeds; LEARNED_CAPTIONER=0 leaves the learned-captioner runs out, LEARNED_CAPTIONER=only runs only
# them. Two sweeps cannot share a folder, so a core is kept busy by two processes, one per folder:
#   WORKERS=1 LEARNED_CAPTIONER=only bash results/reproduce-standard.sh &
#   WORKERS=1 LEARNED_CAPTIONER=0 bash results/reproduce-standard.sh &
set -euo pipefail
cd "$(dirname "$0")/.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/standard
WORKERS=(--workers "${WORKERS:-2}")
METHODS=(${METHODS:+--methods "$METHODS"})
LEARNED_CAPTIONER=${LEARNED_CAPTIONER:-1}
[ "$LEARNED_CAPTIONER" = only ] || "$LKBENCH" sweep "$HERE/sweep-references.yaml" "${WORKERS[@]}"
for seed in ${SEEDS:-0 1 2 3 4}; do  # seed by seed: every method has its first seeds early, for a partial compare
  if [ "$LEARNED_CAPTIONER" != 0 ]; then  # first: beside blip-fuseppo it answers "do words from the image help"
    "$LKBENCH" sweep "$HERE/sweep-learned-captioner.yaml" --seeds "$seed" "${WORKERS[@]}"
  fi
  if [ "$LEARNED_CAPTIONER" != only ]; then
    "$LKBENCH" sweep "$HERE/sweep.yaml" --seeds "$seed" "${METHODS[@]}" "${WORKERS[@]}"
  fi
done
RUNS=$HERE/runs
LEARNED_RUNS=$HERE/runs-learned-captioner
FOLDERS=("$RUNS")
[ -d "$LEARNED_RUNS" ] && FOLDERS+=("$LEARNED_RUNS")
"$LKBENCH" compare "${FOLDERS[@]}" --out results/standard
# Its page, with each method's trial 0 beside pid's where a shipped agent (or a run's model) drives it.
"$LKBENCH" report results/standard --clips --replace
