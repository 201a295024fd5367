"""The deterministic policy of every checkpoint of a run, driven by the evaluation protocol on N trials.

Usage: python results/standard-first/checkpoints.py RUN_FOLDER ... [--trials 20] [--json OUT.json]

Each checkpoint is evaluated as ``lkbench eval`` evaluates a finished model (the run's scenario, random
starts, trial i reset with seed 1,000,000 + i, 20 trials in lockstep); the evaluation files go to a
temporary folder, the metrics to stdout (and ``--json``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

from lkbench.protocol import TORCH_THREADS, evaluate, load_policy
from lkbench.run_folder import RunFolder
from lkbench.scenario import scenario_from_dict

KEPT = ("rmse_m", "departure_rate", "collision_rate", "completion", "steering_std", "mean_speed_kmh")


def checkpoint_rows(folder: Path, trials: int) -> list[dict]:
    run = RunFolder(folder)
    config, method = run.read_config()
    scenario = scenario_from_dict(config["scenario"], source=str(run.config_path))
    checkpoints = sorted(folder.glob("checkpoints/model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for checkpoint in [*checkpoints, run.model_path]:
            steps = int(checkpoint.stem.split("_")[1]) if checkpoint != run.model_path else config["steps"]
            files = RunFolder(Path(scratch) / str(steps)).evaluation()
            files.json_path.parent.mkdir(parents=True, exist_ok=True)
            result = evaluate(method, scenario, load_policy(method, checkpoint), trials, files, {})
            rows.append({"run": str(folder), "steps": steps, "trials": trials, **{k: result[k] for k in KEPT}})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(TORCH_THREADS)
    rows = [row for folder in args.runs for row in checkpoint_rows(folder, args.trials)]
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
