#!/usr/bin/env bash
# Does the fast numeric path change what is learned? ppo-pid at the quick budget, seeds 0-2, trained in
# fp32 and in bf16 mixed precision (same seeds, same everything else), 100 evaluation trials each.
set -euo pipefail
cd "$(dirname "$0")/../.."
# These runs used the paper's PPO table, lkbench's defaults when they were made (they depart from it now).
for precision in fp32 bf16; do
  .venv/bin/lkbench sweep results/precision/sweep-$precision.yaml
done
for precision in fp32 bf16; do
  .venv/bin/lkbench compare runs/precision/$precision --out results/precision/$precision
done
