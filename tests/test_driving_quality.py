"""Driving-quality metrics on logs with known answers: steering rate, CAPS smoothness, lateral jerk, headway, TTC."""

import math

import numpy as np
import pandas as pd
import pytest

from lkbench.driving_quality import (
    SMOOTHNESS_WINDOW_S,
    caps_smoothness,
    derivative_squares,
    following,
    windowed_spectrum,
)
from lkbench.metrics import LEADER_METRIC_KEYS, METRIC_KEYS, bootstrap_ci, compute_metrics

STEP_S = 0.1
LANE_M, TARGET_KMH = 4.0, 20.0


def logs(*trials: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Step and episode logs: one trial per dict of columns (``steering``, ``offset_m``, ``leader_gap_m``, ...),
    each a constant or one value per step; ``steps`` steps of STEP_S from t = STEP_S."""
    frames = []
    for trial, columns in enumerate(trials):
        n = columns["steps"]
        base = {"offset_m": 0.0, "speed_kmh": 36.0, "steering": 0.0, "reward": 0.5, "lidar_min_m": 30.0}
        given = {k: v for k, v in columns.items() if k != "steps"}
        frames.append(pd.DataFrame({"trial": trial, "t": STEP_S * np.arange(1, n + 1), **base, **given}))
    steps = pd.concat(frames, ignore_index=True)
    episodes = pd.DataFrame(
        {
            "trial": np.arange(len(trials)),
            "departed": False,
            "collided": False,
            "completion": 1.0,
            "steps": [len(f) for f in frames],
            "end_reason": "duration",
        }
    )
    return steps, episodes


def metrics(*trials: dict) -> dict[str, float]:
    return compute_metrics(*logs(*trials), LANE_M, TARGET_KMH)


def test_a_constant_steering_has_no_rate_and_scores_zero_smoothness():
    m = metrics({"steps": 120, "steering": 0.07, "leader_gap_m": np.nan, "leader_speed_mps": np.nan})
    assert m["steering_rate_rms_radps"] == 0.0 and m["steering_smoothness_rad"] == pytest.approx(0.0, abs=1e-15)
    assert m["lateral_jerk_rms_mps3"] == 0.0


def test_a_sinusoid_steering_has_its_known_rate_and_caps_smoothness():
    amplitude, frequency_hz, steps = 0.1, 1.0, 101  # 100 differences: 10 whole periods
    t = STEP_S * np.arange(1, steps + 1)
    m = metrics({"steps": steps, "steering": amplitude * np.sin(2 * np.pi * frequency_hz * t)})
    omega = 2 * np.pi * frequency_hz
    assert m["steering_rate_rms_radps"] == pytest.approx(
        2 * amplitude * np.sin(omega * STEP_S / 2) / STEP_S / np.sqrt(2)
    )
    # Windows of 50 steps: 25 frequencies, 1 Hz is one of them; Sm = A (2 f0 / fs) / n.
    n = int(SMOOTHNESS_WINDOW_S / STEP_S) // 2
    assert m["steering_smoothness_rad"] == pytest.approx(amplitude * (2 * frequency_hz * STEP_S) / n)


def test_caps_smoothness_grows_with_the_frequency_and_the_amplitude_and_skips_short_trials():
    t = STEP_S * np.arange(100)
    slow, fast = np.sin(2 * np.pi * 0.4 * t), np.sin(2 * np.pi * 2.0 * t)
    rows = np.repeat([0, 1, 2], 100)
    sm = caps_smoothness(np.r_[slow, fast, 2 * fast], rows, 4, STEP_S)
    assert sm[0] < sm[1] and sm[2] == pytest.approx(2 * sm[1]) and np.isnan(sm[3])
    short = caps_smoothness(np.zeros(30), np.zeros(30, dtype=int), 1, STEP_S)  # 3 s: no 5 s window
    assert np.isnan(short[0])


def test_the_windowed_spectrum_puts_a_tone_in_its_bin_and_its_windows_in_their_trials():
    t = STEP_S * np.arange(120)  # trial 0: 2 whole 5 s windows and 20 steps left out; trial 1: 1 window
    tone = 0.3 * np.cos(2 * np.pi * 1.2 * t)  # 1.2 Hz: bin 6 of 50 samples at 10 Hz
    rows = np.r_[np.zeros(120, dtype=int), np.ones(60, dtype=int)]
    spectrum = windowed_spectrum(np.r_[tone, np.full(60, 0.05)], rows, STEP_S)
    assert spectrum.trial.tolist() == [0, 0, 1] and spectrum.amplitude.shape == (3, 25)
    assert spectrum.frequency_hz[6] == pytest.approx(1.2) and spectrum.step_s == STEP_S
    assert spectrum.amplitude[0, 6] == pytest.approx(0.3) and np.delete(spectrum.amplitude[0], 6).max() < 1e-12
    assert spectrum.amplitude[2, 0] == pytest.approx(0.1)  # a constant: 2 |FFT| / N at 0 Hz is twice it
    # A trial's Sm is the mean of its windows'; a window's is the sum of its frequencies' parts.
    sm = caps_smoothness(np.r_[tone, np.full(60, 0.05)], rows, 2, STEP_S)
    assert sm[0] == spectrum.caps_smoothness()[:2].mean()
    low = spectrum.frequency_hz < 1.0
    assert spectrum.caps_smoothness(low)[0] == pytest.approx(0.0, abs=1e-15)
    assert spectrum.caps_smoothness(~low) == pytest.approx(spectrum.caps_smoothness())
    assert sm[0] == pytest.approx(0.3 * (2 * 1.2 * STEP_S) / 25) and sm[1] == pytest.approx(0.0, abs=1e-15)


def test_the_lateral_jerk_of_a_cubic_offset_and_differences_stay_within_a_trial():
    t = STEP_S * np.arange(1, 41)
    m = metrics({"steps": 40, "offset_m": 0.5 * t**3})  # jerk 3 m/s^3
    assert m["lateral_jerk_rms_mps3"] == pytest.approx(3.0)
    # Two trials, one step each side of the boundary: no rate is taken across it.
    squares, count = derivative_squares(np.r_[0.0, 0.0, 1.0, 1.0], np.r_[0.1, 0.2, 0.1, 0.2], np.r_[0, 0, 1, 1], 1, 2)
    assert squares.tolist() == [0.0, 0.0] and count.tolist() == [1.0, 1.0]


def test_a_leader_at_a_known_gap_and_speed_gives_its_headway_and_ttc_and_a_trial_without_one_none():
    ego_mps, gap_m, leader_mps = 10.0, 8.0, 5.0
    followed = {"steps": 30, "speed_kmh": ego_mps * 3.6, "leader_gap_m": gap_m, "leader_speed_mps": leader_mps}
    alone = {"steps": 30, "speed_kmh": ego_mps * 3.6, "leader_gap_m": np.nan, "leader_speed_mps": np.nan}
    m = metrics(followed, alone)
    assert m["headway_min_s"] == pytest.approx(gap_m / ego_mps)  # the trial alone has no headway
    assert m["headway_under_1s_share"] == pytest.approx(0.5)  # of all the time driven
    assert m["ttc_min_s"] == pytest.approx(gap_m / (ego_mps - leader_mps))
    nobody = metrics({**alone})
    assert all(math.isnan(nobody[k]) for k in ("headway_min_s", "ttc_min_s")) and nobody["headway_under_1s_share"] == 0


def test_ttc_only_while_closing_in_and_an_overlap_is_a_zero_gap():
    gap = np.r_[20.0, 12.0, -0.5, 6.0]
    leader = np.r_[12.0, 8.0, 5.0, 5.0]
    ego = np.full(4, 10.0)
    followed = following(gap, leader, ego, np.r_[0, 0, 1, 2], 3)
    assert followed.min_headway_s.tolist() == pytest.approx([1.2, 0.0, 0.6]) and followed.short_steps.tolist() == [
        0,
        1,
        1,
    ]
    assert followed.min_ttc_s.tolist() == pytest.approx([6.0, 0.0, 1.2])  # trial 0 closes only on its second step
    opening = following(np.r_[5.0, np.nan], np.r_[12.0, np.nan], np.r_[10.0, 10.0], np.r_[0, 1], 2)
    assert opening.min_ttc_s.tolist() == [np.inf, np.inf] and opening.led.tolist() == [True, False]


def test_the_shortest_ttc_is_the_harmonic_mean_over_the_trials_with_a_leader():
    closing = {"steps": 30, "leader_gap_m": 8.0, "leader_speed_mps": 6.0}  # 10 m/s: TTC 2 s
    opening = {"steps": 30, "leader_gap_m": 8.0, "leader_speed_mps": 12.0}  # never closes in: inf
    alone = {"steps": 30, "leader_gap_m": np.nan, "leader_speed_mps": np.nan}
    assert metrics(closing, opening, alone)["ttc_min_s"] == pytest.approx(2 / (1 / 2 + 0))
    assert metrics(opening)["ttc_min_s"] == np.inf
    low, high = bootstrap_ci(*logs(closing, opening), LANE_M, TARGET_KMH, n_boot=200)["ttc_min_s"]
    assert low == pytest.approx(2.0) and high == np.inf  # a quarter of the resamples draw no trial that closes in
    crashed = {"steps": 30, "leader_gap_m": -0.5, "leader_speed_mps": 6.0}
    assert metrics(closing, crashed)["ttc_min_s"] == pytest.approx(0.0, abs=0.01)


def test_logs_without_the_leader_columns_leave_the_leader_metrics_out():
    steps, episodes = logs({"steps": 60, "steering": 0.1 * (-1.0) ** np.arange(60)})
    m = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    assert tuple(m) == tuple(k for k in METRIC_KEYS if k not in LEADER_METRIC_KEYS)
    assert m["steering_rate_rms_radps"] == pytest.approx(2.0)  # +-0.1 rad every 0.1 s
    assert not set(LEADER_METRIC_KEYS) & set(bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, n_boot=50))


def test_the_bootstrap_resamples_the_per_trial_minima_with_the_trials():
    trials = [
        {"steps": 60, "leader_gap_m": gap, "leader_speed_mps": 5.0, "steering": 0.02 * k * (-1.0) ** np.arange(60)}
        for k, gap in enumerate((5.0, 10.0, 15.0, 20.0), start=1)
    ]
    steps, episodes = logs(*trials)
    point = compute_metrics(steps, episodes, LANE_M, TARGET_KMH)
    harmonic_ttc_s = 4 / (1 / 1 + 1 / 2 + 1 / 3 + 1 / 4)
    assert point["headway_min_s"] == pytest.approx(1.25) and point["ttc_min_s"] == pytest.approx(harmonic_ttc_s)
    ci = bootstrap_ci(steps, episodes, LANE_M, TARGET_KMH, n_boot=400)
    for key, (lowest, highest) in {"headway_min_s": (0.5, 2.0), "ttc_min_s": (1.0, 4.0)}.items():
        low, high = ci[key]
        assert lowest <= low < point[key] < high <= highest
    low, high = ci["steering_rate_rms_radps"]
    assert 0.4 <= low < point["steering_rate_rms_radps"] < high <= 1.6


def test_rows_out_of_order_give_the_same_metrics():
    t = STEP_S * np.arange(1, 61)
    steps, episodes = logs(
        {"steps": 60, "steering": np.sin(2 * np.pi * 0.8 * t), "offset_m": 0.1 * np.sin(t)},
        {"steps": 60, "steering": np.cos(2 * np.pi * 1.3 * t), "leader_gap_m": 9.0, "leader_speed_mps": 4.0},
    )
    shuffled = steps.sample(frac=1.0, random_state=0)
    assert compute_metrics(shuffled, episodes, LANE_M, TARGET_KMH) == pytest.approx(
        compute_metrics(steps, episodes, LANE_M, TARGET_KMH), nan_ok=True
    )
