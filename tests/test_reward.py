"""The hybrid reward and its linear variant against hand-computed values."""

import numpy as np
import pytest

from lkbench.reward import REWARD_TERMS, compute_reward, compute_rewards, headway_terms, lidar_term, lidar_terms
from lkbench.scenario import Headway, Reward

CFG = Reward()  # the paper's table: ramp on [4, 8] m, danger under 2.8 m, bonus on [3, 4] and [8, 10] m


@pytest.mark.parametrize(
    "m, expected",
    [
        (0.0, -10.0),  # danger: -10 + 2 m
        (2.0, -6.0),
        (2.79, -10.0 + 5.58),
        (2.8, 0.0),  # d_crit itself is not danger; below the first bonus range
        (2.9, 0.0),
        (3.0, 5.0),  # bonus range [3, 4], closed
        (3.5, 5.0),
        (4.0, -5.0 + 5.0),  # ramp start -5 (8 - 4) / 4 = -5, plus the [3, 4] bonus
        (6.0, -2.5),
        (7.0, -1.25),
        (8.0, 0.0 + 5.0),  # ramp end 0, plus the [8, 10] bonus
        (9.0, 5.0),
        (10.0, 5.0),
        (10.01, 0.0),
        (80.0, 0.0),
    ],
)
def test_lidar_term_branches(m, expected):
    assert lidar_term(m, CFG) == pytest.approx(expected)


def test_lidar_terms_is_elementwise():
    m = np.array([2.0, 3.5, 6.0, 9.0, 50.0])
    np.testing.assert_allclose(lidar_terms(m, CFG), [-6.0, 5.0, -2.5, 5.0, 0.0])


def test_centred_at_target_speed_far_from_obstacles():
    total, terms = compute_reward(0.0, 20.0, 80.0, False, CFG)
    assert total == pytest.approx(0.3)  # only w_lane * 1
    assert terms == {"lane": 1.0, "center": 0.0, "speed": 0.0, "lidar": 0.0, "total": total}


def test_hybrid_by_hand():
    # d = 0.5 m: lane = 1 - 0.5 * 235 / 500 = 0.765; center = -2.5 (0.5 * 235 / 400)^2 = -2.5 * 0.29375^2;
    # speed = -((15 - 20) / 20)^2 = -0.0625; lidar at 6 m = -2.5.
    total, terms = compute_reward(-0.5, 15.0, 6.0, False, CFG)
    center = -2.5 * 0.29375**2
    assert terms["lane"] == pytest.approx(0.765)
    assert terms["center"] == pytest.approx(center)
    assert terms["speed"] == pytest.approx(-0.0625)
    assert terms["lidar"] == pytest.approx(-2.5)
    assert total == pytest.approx(0.3 * 0.765 + 0.2 * -0.0625 + 0.3 * -2.5 / 10 + 0.2 * center)


def test_linear_variant_by_hand():
    total, terms = compute_reward(0.5, 15.0, 6.0, False, Reward(variant="linear"))
    assert terms["center"] == pytest.approx(-2.5 * 0.29375)
    assert terms["speed"] == pytest.approx(-0.25)
    assert terms["lane"] == pytest.approx(0.765)
    assert total == pytest.approx(0.3 * 0.765 + 0.2 * -0.25 + 0.3 * -0.25 + 0.2 * -2.5 * 0.29375)


def test_total_is_clipped_to_r_clip():
    assert compute_reward(0.0, 20.0, 80.0, False, Reward(w_lane=2.0))[0] == 1.0
    assert compute_reward(4.0, 20.0, 80.0, False, CFG)[0] == -1.0  # centre term -13.8 weighted


def test_failure_gives_the_unclipped_penalty():
    total, terms = compute_reward(1.9, 20.0, 1.0, True, CFG)
    assert total == -3.0
    assert terms["total"] == -3.0
    assert terms["lidar"] == pytest.approx(-8.0)  # terms are still reported


def test_vectorised_matches_scalar():
    offsets, speeds = np.array([0.0, -0.5, 1.2, 3.0]), np.array([20.0, 15.0, 28.0, 5.0])
    lidar, failed = np.array([80.0, 6.0, 3.5, 1.0]), np.array([False, False, False, True])
    for variant in ("hybrid", "linear"):
        cfg = Reward(variant=variant)
        total, terms = compute_rewards(offsets, speeds, lidar, failed, cfg)
        assert set(terms) == set(REWARD_TERMS) | {"total"}
        for i in range(4):
            one_total, one_terms = compute_reward(offsets[i], speeds[i], lidar[i], failed[i], cfg)
            assert total[i] == pytest.approx(one_total)
            for name, value in one_terms.items():
                assert terms[name][i] == pytest.approx(value)


@pytest.mark.parametrize(
    "gap_m, speed_kmh, expected",
    [
        (np.nan, 20.0, 0.0),  # no car ahead
        (20.0, 20.0, 0.0),  # 3.6 s: safe
        (15.0, 36.0, 0.0),  # exactly 1.5 s
        (10.0, 36.0, -1 / 3),  # 1 s of the 1.5 asked
        (5.0, 36.0, -2 / 3),
        (0.0, 36.0, -1.0),  # touching
        (-0.5, 0.0, -1.0),  # overlapping, even standing still
        (3.0, 0.0, 0.0),  # standing still behind it: not closing in
    ],
)
def test_headway_term_known_answers(gap_m, speed_kmh, expected):
    assert headway_terms(gap_m, speed_kmh, 1.5) == pytest.approx(expected)


def test_the_headway_term_is_opt_in_and_weighted_inside_the_clip():
    paper_total, paper_terms = compute_reward(0.0, 36.0, 80.0, False, CFG, leader_gap_m=5.0)
    assert "headway" not in paper_terms  # the paper's reward reads no leader
    with_gap = CFG.model_copy(update={"headway": Headway(min_s=1.5, weight=0.3)})
    total, terms = compute_reward(0.0, 36.0, 80.0, False, with_gap, leader_gap_m=5.0)
    assert terms["headway"] == pytest.approx(-2 / 3)
    assert total == pytest.approx(paper_total - 0.3 * 2 / 3)
    assert compute_reward(0.0, 36.0, 80.0, True, with_gap, leader_gap_m=5.0)[0] == -CFG.r_fail


def test_the_shipped_headway_scenario_rewards_a_safe_gap_in_the_environment():
    from baselines.classical import LaneKeepingAssistant
    from lkbench.env import LaneKeepingEnv

    env, steer = LaneKeepingEnv("curved-traffic-headway"), LaneKeepingAssistant()
    obs, _ = env.reset(seed=0)
    seen = []
    for _ in range(600):
        action = np.array(steer(obs, env), dtype=np.float32)
        action[1] = 1.0  # full speed: it closes on the traffic ahead
        obs, _, done, truncated, info = env.step(action)
        gap_m, speed_kmh = info["leader_gap_m"], info["speed_kmh"]
        want = 0.0 if gap_m is None else float(headway_terms(gap_m, speed_kmh, 1.5))
        assert info["rewards"]["headway"] == pytest.approx(want)
        seen.append(want)
        if done or truncated:
            break
    assert min(seen) < 0  # full speed into the traffic ahead: it closed in
