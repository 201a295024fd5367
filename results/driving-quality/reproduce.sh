#!/usr/bin/env bash
# Remakes results/driving-quality (issue 41's experiments): sweep-caps.yaml (blip-fuseppo, vl-safe and ddpg with
# both CAPS terms at 0.1) and sweep-headway.yaml (blip-fuseppo trained with the headway term), seeds 0-2 at the
# standard budget, then `lkbench compare` of them beside results/standard's seeds 0-2 of the
# same methods and pid (the runs without: nothing in their code path has changed since, and their committed logs
# hold what the driving-quality metrics need). Many hours (a CAPS update forwards up to three times the
# minibatch); every step is resumable: finished runs are skipped, an interrupted one resumes from its last
# checkpoint or the resume point saved at SIGTERM or Ctrl-C.
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/driving-quality
# Two lanes, one run each on one core; each lane's sweeps keep their own run folders (a sweep holds its folder),
# and blip-fuseppo's runs, which the issue's goals are about, come first in both. A run's logs are compacted as
# its lane goes on, so that each finished run can be committed as it finishes.
lane() {  # SWEEP_FILE METHOD OUT: the method's seeds 0-2 one at a time into the run folders under OUT
  local seed
  for seed in 0 1 2; do
    "$LKBENCH" sweep "$1" --methods "$2" --seeds "$seed" --workers 1 --out "$3"
    "$LKBENCH" compact "$3"
  done
}
caps_lane() {
  lane "$HERE/sweep-caps.yaml" blip-fuseppo "$HERE/runs-caps"
  lane "$HERE/sweep-caps.yaml" vl-safe "$HERE/runs-caps"
}
headway_then_ddpg_lane() {
  lane "$HERE/sweep-headway.yaml" blip-fuseppo "$HERE/runs-headway"
  lane "$HERE/sweep-caps.yaml" ddpg "$HERE/runs-caps-ddpg"
}
caps_lane &
caps_pid=$!
headway_then_ddpg_lane &
other_pid=$!
status=0
wait "$caps_pid" || status=$?
wait "$other_pid" || status=$?
[ "$status" -eq 0 ] || exit "$status"
without=()
for method in blip-fuseppo vl-safe ddpg; do
  for seed in 0 1 2; do without+=("results/standard/runs/curved-traffic__${method}__seed$seed"); done
done
"$LKBENCH" compare "$HERE/runs-caps" "$HERE/runs-caps-ddpg" "$HERE/runs-headway" "${without[@]}" \
  results/standard/runs/curved-traffic__pid__seed0 --out "$HERE"
