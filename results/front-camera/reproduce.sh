#!/usr/bin/env bash
# The bird's-eye camera against the paper's front camera: ppo-pid at the quick budget (8,192 steps,
# 20 evaluation trials), seeds 0 and 1, on `paper` (camera.view: bev) and `paper-front` (the same
# scenario with camera.view: front), then `lkbench compare` into this folder.
# Rerunnable: finished runs are skipped. Models and TensorBoard logs are git-ignored.
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
"$LKBENCH" sweep results/front-camera/sweep.yaml --workers "${WORKERS:-1}"
"$LKBENCH" compare results/front-camera/runs --out results/front-camera
