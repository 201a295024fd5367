#!/usr/bin/env bash
# Copies the small files of the run folders behind docs/learning.md (config, metrics, checkpoint
# evaluations, training and diagnostics logs; no models, no per-step parquet logs) into this folder.
# Usage: bash results/learning/collect.sh RUN_FOLDER...
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
for run in "$@"; do
  name="$(basename "$run")"
  mkdir -p "$here/$name/checkpoints"
  cp "$run"/config.yaml "$run"/status.json "$run"/train.csv "$here/$name/"
  for optional in "$run"/eval*.json "$run"/diagnostics.csv; do
    [ -e "$optional" ] && cp "$optional" "$here/$name/"
  done
  for evaluation in "$run"/checkpoints/eval-*.json; do
    [ -e "$evaluation" ] && cp "$evaluation" "$here/$name/checkpoints/"
  done
done
