#!/usr/bin/env bash
# Remakes results/driving-quality (issue 41's experiments): sweep-caps.yaml (blip-fuseppo, vl-safe and ddpg with
# both CAPS terms at 0.1) and sweep-headway.yaml (blip-fuseppo trained with the headway term), seeds 0-2 at the
# standard budget, two runs side by side, then `lkbench compare` of them beside results/standard's seeds 0-2 of the
# same methods and pid (the runs without: nothing in their code path has changed since, and their committed logs
# hold what the driving-quality metrics need). Many hours (a CAPS update forwards up to three times the
# minibatch); every step is resumable: finished runs are skipped, an interrupted one resumes from its last
# checkpoint or the resume point saved at SIGTERM or Ctrl-C. Finished runs are committed with their logs compacted.
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/driving-quality
"$LKBENCH" sweep "$HERE/sweep-caps.yaml"
"$LKBENCH" sweep "$HERE/sweep-headway.yaml"
"$LKBENCH" compact "$HERE/runs-caps" "$HERE/runs-headway"
without=()
for method in blip-fuseppo vl-safe ddpg; do
  for seed in 0 1 2; do without+=("results/standard/runs/curved-traffic__${method}__seed$seed"); done
done
"$LKBENCH" compare "$HERE/runs-caps" "$HERE/runs-headway" "${without[@]}" results/standard/runs/curved-traffic__pid__seed0 \
  --out "$HERE"
