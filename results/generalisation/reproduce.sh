#!/usr/bin/env bash
# Remakes results/generalisation: the sweep files beside this script, seed by seed so that every method has
# its first seed early, then `lkbench compare`. It takes many hours (each learner's run trains 100,000 steps
# and drives about 400 evaluation trials); every step is resumable: finished runs are skipped, an
# interrupted one resumes from its last checkpoint (or the resume point saved at SIGTERM or Ctrl-C).
# Finished runs are committed as they finish without model.zip and checkpoints; each one's policy is
# exported beside them as a compact agent (`lkbench agents export`, weights without optimiser state).
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/generalisation
for seed in ${SEEDS:-0 1 2}; do
  "$LKBENCH" sweep "$HERE/sweep.yaml" --seeds "$seed"
  "$LKBENCH" sweep "$HERE/sweep-references.yaml"  # skipped once done
  "$LKBENCH" sweep "$HERE/sweep-learned-captioner.yaml" --seeds "$seed"
  "$LKBENCH" sweep "$HERE/sweep-levels.yaml" --seeds "$seed"
done
"$LKBENCH" compare "$HERE/runs" "$HERE/runs-learned-captioner" --out "$HERE"
