"""Why an episode ends: the end reasons, named once, and the rules that pick one, as a pure function.

The rules read one step's facts (what the sensors measured, where the car is) and two counters that
carry over between steps; :func:`end_reason` returns the first rule that fires, in the order of
:class:`EndReason`, or None while the episode goes on. Failures end the episode as ``terminated``
with the reward's failure penalty; the others truncate it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from lkbench.scenario import Termination

__all__ = ["EndReason", "FAILURES", "DEPARTURES", "SAFETY_EVENTS", "TRUNCATIONS", "StepFacts", "Counters", "end_reason"]


class EndReason(StrEnum):
    """Values of ``info['end_reason']``; a member equals (and hashes as) its string."""

    COLLISION = "collision"
    OFF_ROAD = "off_road"  # the car's centre beyond the kerb or guardrail
    LANE_DEPARTURE = "lane_departure"  # |offset| > d_reset_m
    LIDAR_PROXIMITY = "lidar_proximity"  # LiDAR minimum < d_fail_m on fail_repeats steps in a row
    STALLED = "stalled"  # slower than stall_speed_kmh for stall_s in a row
    DURATION = "duration"
    END_OF_ROAD = "end_of_road"


FAILURES = frozenset(
    {EndReason.COLLISION, EndReason.OFF_ROAD, EndReason.LANE_DEPARTURE, EndReason.LIDAR_PROXIMITY, EndReason.STALLED}
)
"""End reasons that terminate the episode with the failure penalty."""
DEPARTURES = frozenset({EndReason.OFF_ROAD, EndReason.LANE_DEPARTURE})
"""End reasons counted by the ``departure_rate`` metric."""
SAFETY_EVENTS = FAILURES - {EndReason.STALLED}
"""Failures that are unsafe (VL-SAFE's cost): a stall is a failure to drive, not a danger."""
TRUNCATIONS = frozenset({EndReason.DURATION, EndReason.END_OF_ROAD})


@dataclass(frozen=True)
class StepFacts:
    """What the rules need of one step; distances in metres, the lateral ones from the lane or road centre."""

    crashed: bool
    offset_m: float  # from the ego lane's centre
    lateral_from_road_centre_m: float
    lidar_min_m: float
    speed_kmh: float
    at_road_end: bool
    time_s: float


@dataclass
class Counters:
    """Steps in a row that a rule has held so far (reset with the episode)."""

    lidar_violations: int = 0
    stalled_steps: int = 0


def end_reason(
    facts: StepFacts,
    counters: Counters,
    rules: Termination,
    road_half_width_m: float,
    duration_s: float,
    policy_hz: int,
) -> EndReason | None:
    """The reason this step ends the episode, or None; updates ``counters`` (call once per step)."""
    counters.lidar_violations = counters.lidar_violations + 1 if facts.lidar_min_m < rules.d_fail_m else 0
    counters.stalled_steps = counters.stalled_steps + 1 if facts.speed_kmh < rules.stall_speed_kmh else 0
    if facts.crashed:
        return EndReason.COLLISION
    if abs(facts.lateral_from_road_centre_m) > road_half_width_m:
        return EndReason.OFF_ROAD
    if abs(facts.offset_m) > rules.d_reset_m:
        return EndReason.LANE_DEPARTURE
    if counters.lidar_violations >= rules.fail_repeats:
        return EndReason.LIDAR_PROXIMITY
    if counters.stalled_steps >= max(1, round(rules.stall_s * policy_hz)):
        return EndReason.STALLED
    if facts.at_road_end:
        return EndReason.END_OF_ROAD
    if facts.time_s >= duration_s - 1e-9:
        return EndReason.DURATION
    return None
