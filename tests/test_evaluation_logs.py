"""The evaluation logs as files: float32 steps, the trial statistics in the episode log (every metric and
interval from them alone, bit-identical), and `lkbench compact` (what compare reads, nothing more)."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from lkbench.compare import compare
from lkbench.evaluation_logs import COMPARED_STEP_COLUMNS, compact_run, read_steps
from lkbench.metrics import (
    TRIAL_STATISTIC_COLUMNS,
    bootstrap_ci,
    bootstrap_draws,
    compute_metrics,
    metrics_by_group,
    with_trial_statistics,
)
from lkbench.run_folder import RunFolder, RunInputError

LANE_M, TARGET_KMH = 3.5, 30.0


def logs(trials=4, steps_per_trial=25, leader=True, seed=0):
    """A step log of random drives (with or without the leader columns) and its episode log."""
    rng = np.random.default_rng(seed)
    n = trials * steps_per_trial
    steps = pd.DataFrame(
        {
            "trial": np.repeat(np.arange(trials), steps_per_trial),
            "t": np.tile(np.arange(1, steps_per_trial + 1) / 10, trials),
            "offset_m": rng.normal(0.1, 0.2, n),
            "speed_kmh": rng.normal(30, 2, n),
            "steering": rng.normal(0, 0.1, n),
            "reward": 0.5,
            "lidar_min_m": 9.0,
            "caption": "",
            **({"leader_gap_m": rng.uniform(5, 30, n), "leader_speed_mps": 7.0} if leader else {}),
        }
    )
    episodes = pd.DataFrame(
        {
            "trial": np.arange(trials),
            "seed": 100 + np.arange(trials),
            "steps": steps_per_trial,
            "return": 10.0,
            "departed": [True] + [False] * (trials - 1),
            "collided": False,
            "completion": [0.4] + [1.0] * (trials - 1),
            "end_reason": ["lane_departure"] + ["duration"] * (trials - 1),
        }
    )
    return steps, episodes


@pytest.mark.parametrize("leader", [True, False])
def test_every_metric_interval_and_group_from_the_trial_statistics_alone_is_bit_identical(leader):
    steps, episodes = logs(leader=leader)
    carried = with_trial_statistics(steps, episodes, LANE_M, TARGET_KMH)
    assert set(TRIAL_STATISTIC_COLUMNS) <= set(carried.columns) and len(carried) == len(episodes)
    assert compute_metrics(None, carried, LANE_M, TARGET_KMH) == compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert ("headway_min_s" in compute_metrics(None, carried, LANE_M, TARGET_KMH)) is leader
    both = [(steps, episodes), (None, carried)]
    from_steps, from_stats = (bootstrap_draws(s, e, LANE_M, TARGET_KMH, 50, seed=3) for s, e in both)
    assert from_steps.keys() == from_stats.keys() and "rmse_m" in from_steps
    for key in from_steps:
        np.testing.assert_array_equal(from_stats[key], from_steps[key])
    groups = np.array([0, 1, 1, 0])
    by_steps, by_stats = (metrics_by_group(s, e, LANE_M, TARGET_KMH, groups) for s, e in both)
    assert by_steps.keys() == by_stats.keys() and "rmse_m" in by_steps
    for key in by_steps:
        np.testing.assert_array_equal(by_stats[key], by_steps[key])


def test_trial_statistics_refuse_another_lane_width_and_a_missing_step_log():
    steps, episodes = logs()
    carried = with_trial_statistics(steps, episodes, LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match=r"computed for lane_width_m 3.5, asked for 4"):
        compute_metrics(None, carried, 4.0, TARGET_KMH)
    with pytest.raises(ValueError, match="no trial statistics"):
        compute_metrics(None, episodes, LANE_M, TARGET_KMH)


def old_run(root, name, scenario="curved-traffic", **logs_kwargs):
    """A finished run folder as an lkbench before the trial statistics wrote it: float64 steps, bare episodes."""
    folder = root / name
    folder.mkdir(parents=True)
    (folder / "status.json").write_text(json.dumps({"state": "complete", "wall_s": 3.0}))
    (folder / "config.yaml").write_text(yaml.safe_dump({"method": "pid", "seed": 0, "budget": "quick"}))
    pd.DataFrame(columns=["timestep", "return", "length", "mean_abs_offset_m", "mean_speed_kmh"]).to_csv(
        folder / "train.csv", index=False
    )
    for suffix, scenario_name in (("", scenario), ("-night-rain", "night-rain")):
        steps, episodes = logs(**logs_kwargs)
        steps.to_parquet(folder / f"eval_steps{suffix}.parquet")
        episodes.to_parquet(folder / f"eval_episodes{suffix}.parquet")
        ci = bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, seed=0)
        result = {
            **compute_metrics(steps, episodes, LANE_M, TARGET_KMH),
            "ci95": {k: list(v) for k, v in ci.items()},
            "method": "pid",
            "seed": 0,
            "budget": "quick",
            "steps_trained": 0,
            "trained_on": scenario,
            "scenario": scenario_name,
            "trials": len(episodes),
            "eval_seed_base": 1_000_000,
            "lane_width_m": LANE_M,
            "target_speed_kmh": TARGET_KMH,
        }
        (folder / f"eval{suffix}.json").write_text(json.dumps(result))
    return folder


def test_compacting_an_older_run_keeps_its_metrics_and_what_compare_reads_and_nothing_else(tmp_path):
    run = old_run(tmp_path / "runs", "pid-0", trials=20, steps_per_trial=200)
    compare([tmp_path / "runs"], tmp_path / "before")
    done = compact_run(run)
    assert done.removed == [run / "eval_steps-night-rain.parquet"] and done.unchanged == []
    assert done.bytes_after < done.bytes_before
    files = RunFolder(run).evaluation()
    own = pd.read_parquet(files.steps_path)
    assert tuple(own.columns) == COMPARED_STEP_COLUMNS and own["steering"].dtype == np.float16
    for suffix in ("", "-night-rain"):
        result = json.loads((run / f"eval{suffix}.json").read_text())
        episodes = pd.read_parquet(run / f"eval_episodes{suffix}.parquet")
        recomputed = compute_metrics(None, episodes, LANE_M, TARGET_KMH)
        np.testing.assert_equal(recomputed, {k: result[k] for k in recomputed})  # NaN equal to NaN
        intervals = bootstrap_ci(None, episodes, LANE_M, TARGET_KMH, seed=0)
        assert {k: list(v) for k, v in intervals.items()} == result["ci95"]
    compare([tmp_path / "runs"], tmp_path / "after")
    tables = sorted(p.name for p in (tmp_path / "before").glob("*.csv"))
    assert tables and tables == sorted(p.name for p in (tmp_path / "after").glob("*.csv"))
    for name in tables:
        assert (tmp_path / "after" / name).read_text() == (tmp_path / "before" / name).read_text(), name
    again = compact_run(run)
    assert again.removed == [] and again.bytes_after == again.bytes_before == done.bytes_after


def test_what_a_compacted_run_no_longer_has_is_named_not_guessed(tmp_path):
    run = old_run(tmp_path, "pid-0")
    compact_run(run)
    folder = RunFolder(run)
    with pytest.raises(RunInputError, match=r"no step log \(lkbench compact keeps only the run's own"):
        read_steps(folder.evaluation("night-rain"))
    compacted = r"no column offset_m \(a step log compacted by lkbench compact holds trial, t, steering\)"
    with pytest.raises(RunInputError, match=compacted):
        read_steps(folder.evaluation(), ["trial", "offset_m"])
    assert folder.evaluation("night-rain").finished()


def test_an_unfinished_run_is_not_compacted(tmp_path):
    run = old_run(tmp_path, "pid-0")
    (run / "status.json").write_text(json.dumps({"state": "interrupted"}))
    with pytest.raises(RunInputError, match=r"not a finished run \(state: interrupted\)"):
        compact_run(run)
    assert (run / "eval_steps-night-rain.parquet").is_file()


def test_a_new_evaluation_writes_float32_steps_and_the_statistics_its_json_holds(tmp_path):
    import torch

    from lkbench.plan import plan_run
    from lkbench.runner import execute_run
    from lkbench.scenario import scenario_from_dict

    torch.set_num_threads(1)
    tiny = scenario_from_dict(
        {"name": "tiny", "road": {"segments": [{"straight": {"length_m": 60}}]}, "episode": {"duration_s": 2.0}}
    )
    plan = plan_run("pid", tiny, steps=1, seed=0, device="cpu", eval_trials=3)
    execute_run(plan, tmp_path / "pid", show_progress=False)
    files = RunFolder(tmp_path / "pid").evaluation()
    steps, episodes = pd.read_parquet(files.steps_path), pd.read_parquet(files.episodes_path)
    assert {steps[c].dtype for c in ("t", "offset_m", "steering", "speed_kmh")} == {np.dtype(np.float32)}
    result = json.loads(files.json_path.read_text())
    from_statistics = compute_metrics(None, episodes, result["lane_width_m"], result["target_speed_kmh"])
    # The JSON writes a metric that is not a number (no car ahead: no headway) as null.
    written = {k: np.nan if result[k] is None else result[k] for k in from_statistics}
    assert any(result[k] is None for k in from_statistics)
    np.testing.assert_equal(from_statistics, written)  # NaN equal to NaN
    assert from_statistics["steps"] == len(steps)


def test_lkbench_compact_reports_each_folder_and_leaves_unfinished_ones_and_bad_paths_alone(tmp_path, capsys):
    from lkbench.cli import main

    runs = tmp_path / "runs"
    old_run(runs, "pid-0", trials=20, steps_per_trial=200)
    unfinished = old_run(runs, "pid-1")
    (unfinished / "status.json").write_text(json.dumps({"state": "running"}))
    assert main(["compact", str(runs)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{runs / 'pid-0'}: logs ") and lines[0].endswith(", 1 step logs removed")
    assert lines[1] == f"left as it is {unfinished}: not a finished run (state: running)"
    assert lines[2].startswith("1 run folders compacted: logs ")
    assert (unfinished / "eval_steps-night-rain.parquet").is_file()
    assert main(["compact", str(tmp_path / "nowhere")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"lkbench compact: {tmp_path / 'nowhere'}: no such folder (allowed: run folders, or folders that hold them)"
    )
