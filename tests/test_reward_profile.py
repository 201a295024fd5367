"""Where the reward peaks: on the lane centre in every shipped scenario and lane, and driving pays."""

import numpy as np
import pytest

from baselines.classical import LaneKeepingAssistant
from lkbench.cli import main
from lkbench.env import LaneKeepingEnv
from lkbench.evaluation import run_episodes
from lkbench.reward_profile import CENTRED_WITHIN_M, off_centre_warnings, reward_profile
from lkbench.scenario import SCENARIO_DIR, load_scenario, scenario_from_dict, shipped_scenarios


def _falls_off_both_sides(offsets, total, best):
    """Non-increasing from the peak outwards (ties allowed), and lower at both ends than at the peak."""
    peak = int(np.argmin(np.abs(offsets - best)))
    left, right = total[: peak + 1], total[peak:]
    return (
        np.all(np.diff(left) >= -1e-9)
        and np.all(np.diff(right) <= 1e-9)
        and total[0] < total[peak] - 0.1
        and total[-1] < total[peak] - 0.1
    )


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_every_shipped_lane_peaks_on_its_centre_and_falls_off_both_sides(name):
    scenario = shipped_scenarios()[name]
    profiles = reward_profile(scenario)
    assert len(profiles) == scenario.road.lanes  # one profile a lane
    for profile in profiles:
        assert abs(profile.best_offset_m) <= CENTRED_WITHIN_M, (profile.lane, profile.best_offset_m)
        assert abs(profile.robust_best_offset_m) <= CENTRED_WITHIN_M, (profile.lane, profile.robust_best_offset_m)
        assert _falls_off_both_sides(profile.offsets_m, profile.total, profile.best_offset_m), profile.lane
        assert _falls_off_both_sides(profile.offsets_m, profile.wandering_total(), profile.robust_best_offset_m)


def _with_shoulder(shoulder_m):
    data = load_scenario("curved-traffic").model_dump(mode="json")
    data["road"]["shoulder_m"] = shoulder_m
    return scenario_from_dict(data)


def test_the_old_one_metre_shoulder_is_the_cliff_beside_the_centre():
    # Kerb 3.0 m from the centre: the bonus band [3, 4] m starts there. The plain maximum is the
    # centre, but 5 cm towards the kerb loses the bonus (0.3 * 5 / 10 = 0.15) and a car that
    # wanders +-0.1 m does best ~0.15 m inwards (what the learners learned).
    lane0, lane1 = reward_profile(_with_shoulder(1.0))
    centre = np.argmin(np.abs(lane0.offsets_m))
    towards_kerb = np.argmin(np.abs(lane0.offsets_m + 0.05))  # lane 0's kerb is on its left
    assert lane0.total[centre] - lane0.total[towards_kerb] == pytest.approx(0.15 + 0.3 * 0.05 / 2.128, abs=0.002)
    assert 0.1 <= lane0.robust_best_offset_m <= 0.2 and -0.2 <= lane1.robust_best_offset_m <= -0.1
    assert lane0.centre_lidar_min_m == pytest.approx(3.0, abs=0.01)


def test_validate_warns_of_an_off_centre_optimum_but_accepts_the_file(tmp_path, capsys):
    path = tmp_path / "kerb3.yaml"
    path.write_text(f"name: kerb3\nextends: {SCENARIO_DIR / 'curved-traffic.yaml'}\nroad: {{shoulder_m: 1.0}}\n")
    assert main(["scenario", "validate", str(path)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("warning: reward: lane" in line and "wandering" in line for line in err)
    assert off_centre_warnings(load_scenario("curved-traffic"), "x") == []


def test_reward_profile_command_writes_a_png_and_one_json_object(tmp_path, capsys):
    import json

    out = tmp_path / "profile.png"
    assert main(["scenario", "reward-profile", "paper", "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["lanes"]) == {"0", "1"} and summary["lanes"]["0"]["best_offset_m"] == 0.0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _episode(scenario, act, seed=3):
    rollout = run_episodes(LaneKeepingEnv(scenario), act, 1, seed)
    return float(rollout.episodes["return"].iloc[0]), rollout.episodes["end_reason"].iloc[0]


def test_standing_still_and_crawling_earn_clearly_less_than_driving_on_the_same_trial():
    scenario = load_scenario("curved-traffic")
    pid = LaneKeepingAssistant()

    def at_speed(kmh):
        return lambda obs, env: env.action_type.to_action(pid.steering_rad(env), kmh)

    still, still_end = _episode(scenario, at_speed(0.0))
    crawl, crawl_end = _episode(scenario, at_speed(5.0))
    drive, drive_end = _episode(scenario, pid)
    assert still_end == "stalled" and crawl_end == drive_end == "duration"
    # Still: ~6 s at most before the stall rule ends it with -3; crawl: 0.34 a step; drive ~0.45.
    assert still < 20 < 150 < crawl < 0.8 * drive, (still, crawl, drive)


def test_the_stall_rule_counts_consecutive_seconds_and_can_be_switched_off():
    data = {
        "name": "s",
        "road": {"segments": [{"straight": {"length_m": 300}}]},
        "ego": {"speed_kmh": 0},
        "termination": {"stall_s": 2.0},
    }
    env = LaneKeepingEnv(scenario_from_dict(data))
    env.reset(seed=0)
    stop = np.array([0.0, -1.0], dtype=np.float32)
    ends = [env.step(stop)[4]["end_reason"] for _ in range(20)]
    assert ends[:19] == [None] * 19 and ends[19] == "stalled"  # 2 s at 10 Hz
    data["termination"] = {"stall_speed_kmh": 0}
    env = LaneKeepingEnv(scenario_from_dict(data))
    env.reset(seed=0)
    assert all(env.step(stop)[4]["end_reason"] is None for _ in range(100))
