#!/usr/bin/env bash
# Does the fast numeric path change what is learned? ppo-pid at the quick budget, seeds 0-2, trained in
# fp32 and in bf16 mixed precision (same seeds, same everything else), 100 evaluation trials each.
set -euo pipefail
cd "$(dirname "$0")/../.."
# These runs used the paper's PPO table, lkbench's defaults when they were made (they depart from it now).
PAPER_PPO=(--set learning_rate=0.0003 --set batch_size=64 --set learning_rate_schedule=constant --set log_std_init=0.0 --set normalize_reward=False)
for precision in fp32 bf16; do
  .venv/bin/lkbench sweep --methods ppo-pid --scenarios curved-traffic --seeds 0,1,2 --budget quick --trials 100 \
    --set precision=$precision "${PAPER_PPO[@]}" --workers 2 --no-compare --out runs/precision/$precision
done
for precision in fp32 bf16; do
  .venv/bin/lkbench compare runs/precision/$precision --out results/precision/$precision
done
