"""The end rules as a pure function: order, counters of steps in a row, and the reason sets."""

import pytest

from lkbench.scenario import Termination
from lkbench.termination import (
    DEPARTURES,
    FAILURES,
    SAFETY_EVENTS,
    TRUNCATIONS,
    Counters,
    EndReason,
    StepFacts,
    end_reason,
)

RULES = Termination(d_reset_m=1.8, d_fail_m=2.0, fail_repeats=3, stall_speed_kmh=3.0, stall_s=0.5)
CALM = StepFacts(
    crashed=False,
    offset_m=0.1,
    lateral_from_road_centre_m=2.1,
    lidar_min_m=3.5,
    speed_kmh=20.0,
    at_road_end=False,
    time_s=1.0,
)


def judge(facts, counters=None, duration_s=60.0):
    return end_reason(facts, counters or Counters(), RULES, road_half_width_m=5.5, duration_s=duration_s, policy_hz=10)


def with_(**changes):
    return StepFacts(**{**CALM.__dict__, **changes})


def test_a_calm_step_goes_on():
    assert judge(CALM) is None


@pytest.mark.parametrize(
    "changes, reason",
    [
        ({"crashed": True, "offset_m": 3.0}, EndReason.COLLISION),  # the first rule wins
        ({"lateral_from_road_centre_m": -5.6, "offset_m": 1.9}, EndReason.OFF_ROAD),
        ({"offset_m": -1.81}, EndReason.LANE_DEPARTURE),
        ({"at_road_end": True, "time_s": 60.0}, EndReason.END_OF_ROAD),
        ({"time_s": 60.0}, EndReason.DURATION),
    ],
)
def test_one_step_rules_in_order(changes, reason):
    assert judge(with_(**changes)) == reason == reason.value


def test_lidar_and_stall_rules_count_steps_in_a_row():
    counters = Counters()
    close = with_(lidar_min_m=1.9)
    assert [judge(close, counters) for _ in range(2)] == [None, None]
    assert judge(CALM, counters) is None and counters.lidar_violations == 0  # the run is broken
    assert [judge(close, counters) for _ in range(3)] == [None, None, EndReason.LIDAR_PROXIMITY]
    counters, slow = Counters(), with_(speed_kmh=2.9)
    assert [judge(slow, counters) for _ in range(5)] == [None] * 4 + [EndReason.STALLED]  # 0.5 s at 10 Hz
    assert judge(with_(speed_kmh=3.0), Counters(stalled_steps=99)) is None  # 3 km/h is not below 3 km/h


def test_reason_sets():
    assert DEPARTURES < SAFETY_EVENTS < FAILURES and EndReason.STALLED in FAILURES - SAFETY_EVENTS
    assert not FAILURES & TRUNCATIONS and FAILURES | TRUNCATIONS == set(EndReason)
    assert "lane_departure" in DEPARTURES  # plain strings (info, parquet logs) match the members
