"""Where finished runs drive in their lanes: RMSE, mean signed offset per lane, LiDAR minimum.

Usage: python results/reward-centre/lane_bias.py LABEL=FOLDER_OF_RUN_FOLDERS ... [--json OUT.json]

A trial's lane is not in the evaluation logs, so it is recovered the way the evaluation drew it:
the run's own scenario with ``random`` starts, reset with the trial's seed. Offsets are positive to
the right of travel; lane 0's kerb is on its left, lane 1's on its right, so "towards the kerb" is
-offset in lane 0 and +offset in lane 1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lkbench.env import LaneKeepingEnv
from lkbench.scenario import scenario_from_dict


def trial_lanes(run: Path, seeds: np.ndarray) -> np.ndarray:
    config = yaml.safe_load((run / "config.yaml").read_text())
    data = config["scenario"]
    data["ego"]["start"] = "random"
    env = LaneKeepingEnv(scenario_from_dict(data), sensors=[])
    lanes = []
    for seed in seeds:
        env.reset(seed=int(seed))
        lanes.append(env.ego_lane)
    return np.array(lanes)


def run_row(run: Path) -> dict:
    result = json.loads((run / "eval.json").read_text())
    steps = pd.read_parquet(run / "eval_steps.parquet")
    episodes = pd.read_parquet(run / "eval_episodes.parquet")
    lane_of_trial = dict(zip(episodes["trial"], trial_lanes(run, episodes["seed"].to_numpy())))
    steps["lane"] = steps["trial"].map(lane_of_trial)
    row = {
        "method": result["method"],
        "seed": result["seed"],
        "rmse_m": result["rmse_m"],
        "rmse_ci95": result["ci95"]["rmse_m"],
        "departure_rate": result["departure_rate"],
        "mean_speed_kmh": result["mean_speed_kmh"],
        "lidar_min_m_mean": float(steps["lidar_min_m"].mean()),
        "lidar_min_m_p05": float(steps["lidar_min_m"].quantile(0.05)),
        "end_reasons": episodes["end_reason"].value_counts().to_dict(),
    }
    for lane, part in steps.groupby("lane"):
        kerb_side = -1.0 if lane == 0 else 1.0
        row[f"lane{lane}_mean_offset_m"] = float(part["offset_m"].mean())
        row[f"lane{lane}_towards_kerb_m"] = float(kerb_side * part["offset_m"].mean())
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", metavar="LABEL=FOLDER")
    parser.add_argument("--json", metavar="OUT.json")
    args = parser.parse_args()
    rows = []
    for group in args.groups:
        label, _, folder = group.partition("=")
        for run in sorted(Path(folder).iterdir()):
            if (run / "status.json").is_file() and json.loads((run / "status.json").read_text())["state"] == "complete":
                rows.append({"reward": label, **run_row(run)})
    frame = pd.DataFrame(rows)
    columns = [
        "reward",
        "method",
        "seed",
        "rmse_m",
        "departure_rate",
        "mean_speed_kmh",
        "lane0_mean_offset_m",
        "lane1_mean_offset_m",
        "lane0_towards_kerb_m",
        "lane1_towards_kerb_m",
        "lidar_min_m_mean",
    ]
    print(frame[columns].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
