#!/usr/bin/env bash
# Remakes results/driving-quality (the driving-quality experiments): sweep-caps.yaml (blip-fuseppo, vl-safe and ddpg with
# both CAPS terms at 0.1) and sweep-headway.yaml (blip-fuseppo trained with the headway term), seeds 0-2 at the
# standard budget, the headway term trained on dense-traffic with its control (sweep-headway-dense.yaml,
# sweep-dense.yaml: seed 0 each) and with the PID feature's speed offset (sweep-headway-dense-speed.yaml),
# then `lkbench compare` of them beside results/standard's seeds 0-2 of the same methods (the runs without:
# nothing in their code path has changed since; their committed logs hold what the driving-quality metrics need
# but the leader's gap, so their headway figures are `-`) and the classical references evaluated here
# (sweep-references.yaml). Many hours (a CAPS update forwards up to three times the minibatch); every step is
# resumable: finished runs are skipped, an interrupted one resumes from its last checkpoint or the resume point
# saved at SIGTERM or Ctrl-C.
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/driving-quality
"$LKBENCH" sweep "$HERE/sweep-references.yaml"  # pid and pid-sensors: evaluations only, minutes
# Two lanes, one run each on one core, take the runs below in their order (blip-fuseppo's first: the issue's
# goals are about it), each the next one free: not begun by the other lane, and in a folder the other lane is not
# sweeping (a sweep holds its --out), so that neither lane waits while runs are left. Each method's CAPS runs have
# their own folder, so that two of them can train at once. A finished run's logs are compacted at once, so that
# it can be committed as it finishes.
RUNS=(  # SWEEP_FILE METHOD SEED FOLDER
  "sweep-caps.yaml blip-fuseppo 0 runs-caps" "sweep-headway.yaml blip-fuseppo 0 runs-headway"
  "sweep-caps.yaml blip-fuseppo 1 runs-caps" "sweep-headway.yaml blip-fuseppo 1 runs-headway"
  "sweep-caps.yaml blip-fuseppo 2 runs-caps" "sweep-headway.yaml blip-fuseppo 2 runs-headway"
  "sweep-caps.yaml ddpg 0 runs-caps-ddpg" "sweep-caps.yaml vl-safe 0 runs-caps-vl-safe"
  "sweep-caps.yaml ddpg 1 runs-caps-ddpg" "sweep-caps.yaml vl-safe 1 runs-caps-vl-safe"
  "sweep-caps.yaml ddpg 2 runs-caps-ddpg" "sweep-caps.yaml vl-safe 2 runs-caps-vl-safe"
  "sweep-headway-dense.yaml blip-fuseppo 0 runs-headway-dense" "sweep-dense.yaml blip-fuseppo 0 runs-dense"
  "sweep-headway-dense-speed.yaml blip-fuseppo 0 runs-headway-dense-speed"
)
CLAIMS=$(mktemp -d)  # the lanes' marks: RUN.done once swept, FOLDER.lock held while a lane sweeps FOLDER
trap 'rm -rf "$CLAIMS"' EXIT
lane() {
  local left item file method seed folder status
  while :; do
    left=0
    for item in "${RUNS[@]}"; do
      read -r file method seed folder <<< "$item"
      [ -e "$CLAIMS/$folder-$method-$seed.done" ] && continue
      left=1
      status=0
      (
        flock -n 9 || exit 75  # the other lane is sweeping this folder: try the next run
        "$LKBENCH" sweep "$HERE/$file" --methods "$method" --seeds "$seed" --workers 1 --out "$HERE/$folder" &&
          "$LKBENCH" compact "$HERE/$folder"  # && : set -e does not reach into a list's subshell
      ) 9> "$CLAIMS/$folder.lock" || status=$?
      [ "$status" -eq 75 ] && continue
      [ "$status" -eq 0 ] || return "$status"
      touch "$CLAIMS/$folder-$method-$seed.done"
      continue 2  # from the first run again: the order above is the order wanted
    done
    [ "$left" -eq 1 ] || return 0
    sleep 60  # every run left is in the folder the other lane is sweeping
  done
}
lane &
first=$!
sleep 5  # the first lane takes the first run
lane &
second=$!
status=0
wait "$first" || status=$?
wait "$second" || status=$?
[ "$status" -eq 0 ] || exit "$status"
without=()
for method in blip-fuseppo vl-safe ddpg; do
  for seed in 0 1 2; do without+=("results/standard/runs/curved-traffic__${method}__seed$seed"); done
done
"$LKBENCH" compare "$HERE/runs-references" "$HERE/runs-caps" "$HERE/runs-caps-ddpg" "$HERE/runs-caps-vl-safe" \
  "$HERE/runs-headway" "$HERE/runs-headway-dense" "$HERE/runs-dense" "$HERE/runs-headway-dense-speed" "${without[@]}" \
  --out "$HERE"
