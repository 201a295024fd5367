"""Evaluation metrics and bootstrap intervals on logs with known answers."""

import json

import numpy as np
import pandas as pd
import pytest

from lkbench.metrics import METRIC_KEYS, bootstrap_ci, compute_metrics, metrics_by_group

LANE_M, TARGET_KMH = 4.0, 20.0


def make_logs(
    offsets_by_trial: list[np.ndarray], speed_kmh: float = 18.0, leader: bool = False, **episode_columns
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Logs of trials at the given offsets; with ``leader`` a car 12 m ahead at 4 m/s (the leader columns)."""
    steps = pd.concat(
        [
            pd.DataFrame(
                {
                    "trial": trial,
                    "t": np.arange(len(offsets)),
                    "offset_m": offsets,
                    "speed_kmh": speed_kmh,
                    "steering": 0.1 * (-1.0) ** np.arange(len(offsets)),
                    "reward": 0.3,
                    "lidar_min_m": 80.0,
                    **({"leader_gap_m": 12.0, "leader_speed_mps": 4.0} if leader else {}),
                }
            )
            for trial, offsets in enumerate(offsets_by_trial)
        ],
        ignore_index=True,
    )
    n = len(offsets_by_trial)
    departed = list(episode_columns.get("departed", [False] * n))
    collided = list(episode_columns.get("collided", [False] * n))
    ends = ["lane_departure" if d else "collision" if c else "duration" for d, c in zip(departed, collided)]
    episodes = pd.DataFrame(
        {
            "trial": np.arange(n),
            "departed": departed,
            "collided": collided,
            "completion": episode_columns.get("completion", [1.0] * n),
            "steps": [len(o) for o in offsets_by_trial],
            "end_reason": episode_columns.get("end_reason", ends),
        }
    )
    return steps, episodes


def test_constant_offset():
    steps, episodes = make_logs([np.full(10, 0.2)] * 3)
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert m["rmse_m"] == pytest.approx(0.2)
    assert m["std_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["nrmse"] == pytest.approx(0.2 / LANE_M)
    assert m["mean_abs_offset_m"] == pytest.approx(0.2)
    assert m["max_abs_offset_m"] == pytest.approx(0.2)
    assert m["mean_speed_kmh"] == pytest.approx(18.0)
    assert m["speed_rmse_kmh"] == pytest.approx(2.0)
    assert m["steering_std"] == pytest.approx(0.1)  # +-0.1 rad alternating
    assert (m["episodes"], m["steps"]) == (3, 30)


def test_each_level_counts_in_its_own_lane_width():
    # A family's levels: 0.35 m off in a 3.5 m lane is a tenth of it, 0.9 m in a 4.5 m lane a fifth.
    steps, episodes = make_logs([np.full(10, 0.35), np.full(10, 0.9)])
    episodes["lane_width_m"] = [3.5, 4.5]
    m = compute_metrics(steps, episodes, 3.5, TARGET_KMH)
    assert m["nrmse"] == pytest.approx(np.sqrt((0.1**2 + 0.2**2) / 2))
    assert m["rmse_m"] == pytest.approx(np.sqrt((0.35**2 + 0.9**2) / 2))
    episodes["lane_width_m"] = LANE_M  # one width: exactly the rmse over it, as logs without the column
    assert compute_metrics(steps, episodes, LANE_M, TARGET_KMH)["nrmse"] == m["rmse_m"] / LANE_M


def test_pooled_offsets_rmse_and_population_std():
    steps, episodes = make_logs([np.array([0.3, -0.1]), np.array([0.3, -0.1, 0.3, -0.1, -0.5])])
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    # Pooled over the 7 steps: 0.3 three times, -0.1 three times, -0.5 once.
    # Squares 3 x 0.09 + 3 x 0.01 + 0.25 = 0.55: RMSE sqrt(0.55 / 7) = 0.2803.
    assert m["rmse_m"] == pytest.approx(np.sqrt(0.55 / 7))
    # Mean (0.9 - 0.3 - 0.5) / 7 = 0.1 / 7; population variance 0.55 / 7 - (0.1 / 7)^2 = 3.84 / 49.
    assert m["std_m"] == pytest.approx(np.sqrt(3.84) / 7)  # sqrt(3.84 / 49) = 0.2799
    assert m["mean_abs_offset_m"] == pytest.approx(1.7 / 7)  # (0.9 + 0.3 + 0.5) / 7
    assert m["max_abs_offset_m"] == pytest.approx(0.5)


def test_rates_and_completion_are_per_episode():
    # Trial 0 is long and the others short: per-episode rates must not weight by steps.
    steps, episodes = make_logs(
        [np.zeros(100), np.zeros(2), np.zeros(3), np.zeros(4)],
        departed=[True, False, False, False],
        collided=[False, True, True, False],
        completion=[1.0, 0.5, 0.25, 0.25],
    )
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert m["departure_rate"] == pytest.approx(0.25)
    assert m["collision_rate"] == pytest.approx(0.5)
    assert m["completion"] == pytest.approx(0.5)
    assert m["failure_rate"] == pytest.approx(0.75)  # one departure and two collisions


def test_failure_rate_counts_every_failure_end_and_no_truncation():
    # A LiDAR-proximity end and a stall are failures that neither departure_rate nor collision_rate counts.
    ends = ["lidar_proximity", "stalled", "duration", "end_of_road", "off_road"]
    steps, episodes = make_logs([np.zeros(5)] * 5, end_reason=ends, departed=[False, False, False, False, True])
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert m["failure_rate"] == pytest.approx(3 / 5)
    assert m["departure_rate"] == pytest.approx(1 / 5) and m["collision_rate"] == 0.0
    low, high = bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, n_boot=500)["failure_rate"]
    assert 0.0 <= low < 3 / 5 < high <= 1.0


def test_keys_order_and_json_ready():
    steps, episodes = make_logs([np.full(5, 0.1)], leader=True)
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert tuple(m) == METRIC_KEYS
    assert type(m["episodes"]) is int and type(m["steps"]) is int
    assert all(type(m[k]) is float for k in METRIC_KEYS[2:])
    json.dumps(m)


def _random_logs(n_trials: int, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    offsets = [rng.normal(rng.normal(0, 0.05), 0.15, rng.integers(50, 150)) for _ in range(n_trials)]
    return make_logs(
        offsets,
        departed=rng.random(n_trials) < 0.2,
        collided=rng.random(n_trials) < 0.1,
        completion=rng.uniform(0.5, 1.0, n_trials),
        leader=True,
    )


def test_the_metrics_of_each_group_of_trials_are_those_of_its_trials_alone():
    steps, episodes = _random_logs(7, seed=4)
    episodes["lane_width_m"] = [3.5, 4.0, 4.5, 3.5, 4.0, 4.5, 3.5]
    groups = np.array([2, 0, 2, 1, 0, 2, 0])
    by_group = metrics_by_group(steps, episodes, LANE_M, TARGET_KMH, groups)
    for group in range(3):
        alone = episodes[groups == group]
        expected = compute_metrics(steps[steps.trial.isin(alone.trial)], alone, LANE_M, TARGET_KMH)
        assert by_group["episodes"][group] == expected["episodes"] == (groups == group).sum()
        for key in METRIC_KEYS[2:]:
            assert by_group[key][group] == pytest.approx(expected[key], rel=1e-9, nan_ok=True), key


def test_bootstrap_contains_the_estimate_and_shrinks_with_more_trials():
    few = _random_logs(10, seed=1)
    many = _random_logs(200, seed=2)
    ci_few = bootstrap_ci(*few, LANE_M, TARGET_KMH, n_boot=500)
    ci_many = bootstrap_ci(*many, LANE_M, TARGET_KMH, n_boot=500)
    point = compute_metrics(*many, LANE_M, TARGET_KMH)
    assert set(ci_many) == set(METRIC_KEYS) - {"episodes", "steps"}
    metrics = ("rmse_m", "std_m", "nrmse", "mean_abs_offset_m", "max_abs_offset_m", "departure_rate", "failure_rate")
    for key in (*metrics, "completion"):
        low, high = ci_many[key]
        assert low <= point[key] <= high, key
    for key in ("rmse_m", "std_m", "mean_abs_offset_m", "departure_rate", "completion"):
        assert np.diff(ci_many[key])[0] < np.diff(ci_few[key])[0], key
    assert bootstrap_ci(*few, LANE_M, TARGET_KMH, n_boot=200, seed=7) == bootstrap_ci(
        *few, LANE_M, TARGET_KMH, n_boot=200, seed=7
    )


def test_bootstrap_of_identical_trials_is_a_point():
    steps, episodes = make_logs([np.full(10, 0.2)] * 5)
    low, high = bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, n_boot=100)["rmse_m"]
    assert low == pytest.approx(0.2) and high == pytest.approx(0.2)


def test_missing_columns_and_empty_logs_are_errors():
    steps, episodes = make_logs([np.full(5, 0.1)])
    with pytest.raises(ValueError, match=r"step log: missing column\(s\) offset_m"):
        compute_metrics(steps.drop(columns="offset_m"), episodes, LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match=r"episode log: missing column\(s\) departed, collided"):
        compute_metrics(steps, episodes.drop(columns=["departed", "collided"]), LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match=r"episode log: missing column\(s\) end_reason"):
        compute_metrics(steps, episodes.drop(columns="end_reason"), LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match="step log: no rows"):
        compute_metrics(steps.iloc[:0], episodes, LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match="episode log: no rows"):
        bootstrap_ci(steps, episodes.iloc[:0], LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match=r"trial\(s\) \[0\] have no row"):
        compute_metrics(steps, episodes.assign(trial=[9]), LANE_M, TARGET_KMH)
    with pytest.raises(ValueError, match="level: 1.5 is out of range"):
        bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, level=1.5)
