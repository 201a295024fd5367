#!/usr/bin/env bash
# The first comparison in results/first-comparison: every method on curved-traffic at the quick budget,
# two training seeds (pid: one, it has no training and the evaluation seeds are fixed), 100 evaluation
# trials on curved-traffic, 20 each on night-rain and fog-worn-markings; then `lkbench compare`.
# Two jobs at a time, one torch thread each (a 2-core machine). Rerun: finished runs are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs/first-comparison}
OUT=${OUT:-results/first-comparison}
GEN_TRIALS=${GEN_TRIALS:-20}
mkdir -p "$RUNS"

job() {  # method seed
  local dir="$RUNS/curved-traffic__$1__seed$2"
  if [ "$(python -c "import sys,json;print(json.load(open(sys.argv[1]))['state'])" "$dir/status.json" 2>/dev/null)" != complete ]; then
    rm -rf "$dir"
    lkbench run --method "$1" --scenario curved-traffic --budget quick --seed "$2" --trials 100 --out "$dir" --json >"$dir.log" 2>&1
  fi
  # Runs evaluated before eval_episodes.parquet existed get their 100 trials again (same seeds, same drives).
  [ -f "$dir/eval_episodes.parquet" ] || lkbench eval "$dir" --trials 100 --json >>"$dir.log" 2>&1
  for other in night-rain fog-worn-markings; do
    [ -f "$dir/eval_episodes-$other.parquet" ] || lkbench eval "$dir" --scenario "$other" --trials "$GEN_TRIALS" --json >>"$dir.log" 2>&1
  done
  echo "done $1 seed $2"
}
export -f job
export RUNS GEN_TRIALS

{
  for seed in 0 1; do echo "ddpg $seed"; done
  for method in blip-fuseppo ppo-pid ppo blip-fuseppo-linear vl-safe; do
    for seed in 0 1; do echo "$method $seed"; done
  done
  echo "pid 0"
} | xargs -P "${JOBS:-2}" -L 1 bash -c 'job $0 $1'

lkbench compare "$RUNS"/*/ --out "$OUT"
