#!/usr/bin/env bash
# The first standard-budget runs: blip-fuseppo, seed 0, in bf16 (this CPU's auto) and in fp32, each alone
# with both cores (16 min and, undisturbed, about 27 min here), then every checkpoint on 20 trials.
set -euo pipefail
cd "$(dirname "$0")/../.."
# These runs used the paper's PPO table, lkbench's defaults when they were made (they depart from it now).
PAPER_PPO=(--set learning_rate=0.0003 --set batch_size=64 --set learning_rate_schedule=constant --set log_std_init=0.0 --set normalize_reward=False)
.venv/bin/lkbench run --method blip-fuseppo --budget standard --seed 0 --threads 2 "${PAPER_PPO[@]}" --out runs/standard/blip-fuseppo-s0
.venv/bin/lkbench run --method blip-fuseppo --budget standard --seed 0 --threads 2 --set precision=fp32 "${PAPER_PPO[@]}" \
  --out runs/standard/blip-fuseppo-s0-fp32
# Every checkpoint and the final model on the protocol's first 20 trials (also kept in each run's checkpoints/).
.venv/bin/lkbench eval runs/standard/blip-fuseppo-s0 --checkpoints --trials 20 --json > results/standard-first/checkpoints-bf16.json
.venv/bin/lkbench eval runs/standard/blip-fuseppo-s0-fp32 --checkpoints --trials 20 --json \
  > results/standard-first/checkpoints-fp32.json
.venv/bin/lkbench show runs/standard/blip-fuseppo-s0 runs/standard/blip-fuseppo-s0-fp32 > results/standard-first/show.txt
