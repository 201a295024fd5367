#!/usr/bin/env bash
# Which of fog-worn-markings' two conditions the learners trained on procedural-family fail: each exported seed-0
# agent of ../agents on 20 trials of dusk-fog (its fog alone) and dusk-worn (its wear alone); the same trials
# as their runs' fog-worn-markings evaluations (eval-fog-worn-markings.json). Minutes.
set -euo pipefail
cd "$(dirname "$0")/../../.."
LKBENCH=${LKBENCH:-.venv/bin/lkbench}
HERE=results/generalisation/wear
for agent in ${AGENTS:-procedural-blip-fuseppo-seed0 procedural-ppo-pid-seed0 procedural-ppo-seed0}; do
  for scenario in dusk-fog dusk-worn; do
    out="$HERE/runs/$agent-$scenario"
    [ -f "$out/eval.json" ] || "$LKBENCH" eval --policy "agent:results/generalisation/agents/$agent.json" \
      --scenario "$HERE/$scenario.yaml" --trials 20 --out "$out"
  done
done
"$LKBENCH" compact "$HERE/runs"
