"""A diagnostic outside the protocol: does a trained policy's speed command respond to the car ahead in its LiDAR?

    python results/driving-quality/front_beams_probe.py RUN SCENARIO TRIAL [TRIAL ...]

Drives the protocol's trial TRIAL of SCENARIO (evaluation seed 1,000,000 + TRIAL) with RUN's deterministic policy,
under the sensing, reward and termination RUN trained with (as ``lkbench eval RUN --scenario SCENARIO`` does).
At every step the policy is also asked for its action on the same observation with the beams within 20 degrees
of the heading reading nothing (the range limit), and the two target speeds are compared over the steps with a
car ahead in the ego's lane nearer than 10 m and over the others. A policy that slows for the leader commands
less with the leader in the scan than with it cleared, near the leader, and about the same elsewhere. Used by
notes.md to ask why the headway term is not learned.
"""

import sys
from pathlib import Path

import numpy as np
import torch

from baselines.agents import BatchedPolicy
from baselines.registry import get_method
from lkbench.protocol import SENSING_SECTIONS, evaluation_scenario, load_policy, method_env
from lkbench.run_folder import read_yaml_file
from lkbench.scenario import load_scenario, scenario_from_dict

FRONT_DEG = 20.0  # the beams cleared: this far either side of the heading
NEAR_M = 10.0  # a leader nearer than this along the lane counts as near


def speed_commands(run: Path, scenario_name: str, trial: int) -> np.ndarray:
    """Per step: the leader's gap (m, NaN without one), the commanded target speed and the one with the front
    beams cleared (km/h)."""
    config = read_yaml_file(run / "config.yaml")
    method = get_method(config["method"])
    data = load_scenario(scenario_name).to_dict()
    data.update({key: config["scenario"][key] for key in SENSING_SECTIONS})
    env = method_env(method, evaluation_scenario(scenario_from_dict(data, source=scenario_name)))
    policy = BatchedPolicy(load_policy(method, run / "model.zip"), 2)
    obs, _ = env.reset(seed=1_000_000 + trial)
    angles_deg = np.linspace(-env.scenario.lidar.fov_deg / 2, env.scenario.lidar.fov_deg / 2, obs["lidar"].shape[0])
    front = np.abs(angles_deg) < FRONT_DEG
    rows, done = [], False
    while not done:
        cleared = {**obs, "lidar": np.where(front, 1.0, obs["lidar"]).astype(obs["lidar"].dtype)}
        actions = policy({key: np.stack([obs[key], cleared[key]]) for key in obs})
        speeds_kmh = (actions[:, 1] + 1.0) / 2.0 * env.action_type.max_speed_mps * 3.6
        obs, _, terminated, truncated, info = env.step(actions[0])
        gap = info.get("leader_gap_m")
        rows.append((np.nan if gap is None else gap, *speeds_kmh))
        done = terminated or truncated
    return np.array(rows)


if __name__ == "__main__":
    torch.set_num_threads(1)
    run_folder, scenario = Path(sys.argv[1]), sys.argv[2]
    print("trial  steps  near: command / cleared (km/h)  elsewhere: command / cleared (km/h)")
    for trial in map(int, sys.argv[3:]):
        rows = speed_commands(run_folder, scenario, trial)
        near = rows[:, 0] < NEAR_M
        near_kmh, elsewhere_kmh = rows[near, 1:].mean(axis=0), rows[~near, 1:].mean(axis=0)
        print(
            f"{trial:5d} {len(rows):6d}  {near_kmh[0]:13.2f} / {near_kmh[1]:5.2f} ({near.sum()} steps)"
            f"  {elsewhere_kmh[0]:18.2f} / {elsewhere_kmh[1]:5.2f}"
        )
