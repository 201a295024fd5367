#!/usr/bin/env bash
# Remakes results/generalisation: the sweep files beside this script, seed by seed so that every method has
# its first seed early, then `lkbench compare`. It takes many hours (each learner's run trains 100,000 steps
# and drives about 400 evaluation trials); every step is resumable: finished runs are skipped, an
# interrupted one resumes from its last checkpoint (or the resume point saved at SIGTERM or Ctrl-C).
# Finished runs are committed as they finish without model.zip and checkpoints, their logs compacted
# (`lkbench compact`); each one's policy is exported beside them as a compact agent (`lkbench agents export`,
# weights without optimiser state).
set -euo pipefail
cd "$(dirname "$0")/../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/generalisation
# Each finished learner's policy as a compact agent in $HERE/agents (evaluate it with
# --policy agent:$HERE/agents/NAME.json), once: procedural-family__ppo__seed1__levels10 -> procedural-ppo-seed1-levels10.
export_agents() {  # RUNS_FOLDER NAME_SUFFIX
  for run in "$1"/procedural-family__*; do
    case "$run" in *__pid__* | *__pid-sensors__*) continue ;; esac
    grep -q '"state": "complete"' "$run/status.json" 2>/dev/null || continue
    parts=$(basename "$run" | sed 's/^procedural-family__//; s/__/ /g')
    read -r method seed levels <<< "$parts"
    name="procedural-$method$2-$seed${levels:+-$levels}"
    [ -f "$HERE/agents/$name.json" ] || "$LKBENCH" agents export "$run" --name "$name" --out "$HERE/agents"
  done
}
for seed in ${SEEDS:-0 1 2}; do
  "$LKBENCH" sweep "$HERE/sweep.yaml" --seeds "$seed"
  "$LKBENCH" sweep "$HERE/sweep-references.yaml"  # skipped once done
  "$LKBENCH" sweep "$HERE/sweep-learned-captioner.yaml" --seeds "$seed"
  "$LKBENCH" sweep "$HERE/sweep-levels.yaml" --seeds "$seed"
  export_agents "$HERE/runs" ""
  export_agents "$HERE/runs-learned-captioner" "-learned-captioner"
  # What is committed of each finished run: its logs reduced to what compare reads (15 MB -> 0.6 MB a run).
  for runs in "$HERE/runs" "$HERE/runs-learned-captioner"; do
    [ -d "$runs" ] && "$LKBENCH" compact "$runs"
  done
done
"$LKBENCH" compare "$HERE/runs" "$HERE/runs-learned-captioner" --out "$HERE"
