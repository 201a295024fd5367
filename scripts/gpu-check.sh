#!/usr/bin/env bash
# The GPU check: training speed on a CUDA device, a few thousand steps of the `paper` budget (224 px),
# and a run whose captions come from a BLIP model on the GPU (a tiny random one written here: no weights
# are downloaded). Everything goes to out/gpu-check/; the summary is printed at the end.
# DEVICE=cpu runs the same commands on the CPU (to try the script without a GPU; slow at 224 px: there
# PAPER_STEPS=2048 TRIALS=2 keep it to minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
DEVICE=${DEVICE:-cuda}
PAPER_STEPS=${PAPER_STEPS:-4096}
TRIALS=${TRIALS:-20}
OUT=out/gpu-check
rm -rf "$OUT" && mkdir -p "$OUT"
threads=$(nproc)

$BIN/lkbench bench train --device "$DEVICE" --threads "$threads" --json | tee "$OUT/bench-train-standard.json"
$BIN/lkbench run --method blip-fuseppo --budget paper --steps "$PAPER_STEPS" --trials "$TRIALS" --seed 0 \
  --device "$DEVICE" --threads "$threads" --out "$OUT/paper-run" --json > "$OUT/paper-run.json"
$BIN/python -c "from pathlib import Path; from lkbench.semantic.tiny import write_tiny_blip; write_tiny_blip(Path('$OUT/tiny-blip'), 'captioning')"
$BIN/lkbench run --method blip-fuseppo --budget smoke --seed 0 --device "$DEVICE" --captioner blip \
  --set scenario.semantic.model="$OUT/tiny-blip" --set scenario.semantic.device="$DEVICE" \
  --out "$OUT/blip-run" --json > "$OUT/blip-run.json"

$BIN/python - "$OUT" "$PAPER_STEPS" <<'PY'
import json, sys
from pathlib import Path
import pandas as pd
out, steps = Path(sys.argv[1]), int(sys.argv[2])
bench = json.loads((out / "bench-train-standard.json").read_text())
status = json.loads((out / "paper-run" / "status.json").read_text())
paper = json.loads((out / "paper-run.json").read_text())
captions = pd.read_parquet(out / "blip-run" / "eval_steps.parquet")["caption"]
train_s = status["wall_s"] - paper["wall_s"]  # the run's wall time less its evaluation
print(json.dumps({
    "device": bench["device"],
    "standard_fast_steps_per_s": bench["fast_steps_per_s"],
    "standard_fast_over_fp32": bench["fast_over_fp32"],
    "standard_run_minutes": bench["standard_run_minutes"],
    "paper_steps": steps,
    "paper_train_steps_per_s": steps / train_s,
    "paper_eval_trials_per_min": 60 * paper["trials"] / paper["wall_s"],
    "paper_rmse_m": paper["rmse_m"],
    "blip_run_state": json.loads((out / "blip-run" / "status.json").read_text())["state"],
    "blip_run_distinct_captions": int(captions.nunique()),
}, indent=1))
PY
