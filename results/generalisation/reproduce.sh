#!/usr/bin/env bash
# Remakes results/generalisation: the sweep files beside this script, then `lkbench compare`. It takes many
# hours (each learner's run trains 100,000 steps and drives about 400 evaluation trials); every step is
# resumable: finished runs are skipped, an interrupted one resumes from its last checkpoint (or the resume point
# saved at SIGTERM or Ctrl-C).
# Two lanes run side by side, one run each on one core (two one-thread runs train about 1.5x as many steps a
# second as one two-thread run on a 2-core machine): the five learners seed by seed (sweep.yaml), and the
# learned captioner's and the training-level counts' runs seed by seed; each lane has its own run folders, as
# one sweep holds a folder at a time. Each finished learner's policy is exported as a compact agent
# (`lkbench agents export`, weights without optimiser state) and its logs compacted (`lkbench compact`)
# as its lane goes on; what is committed of a run leaves out model.zip and its checkpoints.
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/generalisation
SEEDS=${SEEDS:-0 1 2}
# Each finished learner's policy as a compact agent in $HERE/agents (evaluate it with
# --policy agent:$HERE/agents/NAME.json), once: procedural-family__ppo__seed1__levels10 -> procedural-ppo-seed1-levels10.
export_and_compact() {  # RUNS_FOLDER NAME_SUFFIX
  local run parts method seed levels name  # local: the lanes' own loops read $seed after this call
  for run in "$1"/procedural-family__*; do
    case "$run" in *__pid__* | *__pid-sensors__*) continue ;; esac
    grep -q '"state": "complete"' "$run/status.json" 2>/dev/null || continue
    parts=$(basename "$run" | sed 's/^procedural-family__//; s/__/ /g')
    read -r method seed levels <<< "$parts"
    name="procedural-$method$2-$seed${levels:+-$levels}"
    [ -f "$HERE/agents/$name.json" ] || "$LKBENCH" agents export "$run" --name "$name" --out "$HERE/agents"
  done
  # What is committed of each finished run: its logs reduced to what compare reads (15 MB -> 0.6 MB a run).
  "$LKBENCH" compact "$1"
}
learners() {
  for seed in $SEEDS; do
    "$LKBENCH" sweep "$HERE/sweep.yaml" --seeds "$seed"
    export_and_compact "$HERE/runs" ""
  done
}
variants() {
  for seed in $SEEDS; do
    "$LKBENCH" sweep "$HERE/sweep-learned-captioner.yaml" --seeds "$seed"
    export_and_compact "$HERE/runs-learned-captioner" "-learned-captioner"
    "$LKBENCH" sweep "$HERE/sweep-levels.yaml" --seeds "$seed"
    export_and_compact "$HERE/runs-levels" ""
  done
}
"$LKBENCH" sweep "$HERE/sweep-references.yaml"  # pid and pid-sensors: evaluations only, minutes
learners &
learners_pid=$!
variants &
variants_pid=$!
status=0
wait "$learners_pid" || status=$?
wait "$variants_pid" || status=$?
[ "$status" -eq 0 ] || exit "$status"
# With results/standard's runs (the same methods trained on curved-traffic alone, driven on the same named
# scenarios): what training on the family changes, method by method (family_against_one_*.md).
"$LKBENCH" compare "$HERE/runs" "$HERE/runs-learned-captioner" "$HERE/runs-levels" results/standard/runs \
  results/standard/runs-learned-captioner --out "$HERE"
