"""The scene's ground truth for the sensors that read it (``reads_scene = True``): the semantic
channel's template captioner and the template safety scorer.

:class:`SceneObserver` states, from the simulator's truth, what an ideal observer of the camera
would say: the road ahead, the car ahead in the ego's lane, the cars beside. The environment asks
it only when one of its sensors reads the scene. On a highway-env environment's own road,
:mod:`lkbench.wrappers` states the same facts from the road derived from its network, with the
same :func:`traffic_facts`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from lkbench.road import RoadGeometry
from lkbench.scenario import Scenario

__all__ = [
    "SceneFacts",
    "SceneObserver",
    "traffic_facts",
    "LOOKAHEAD_M",
    "LEADER_RANGE_M",
    "NEARBY_AHEAD_M",
    "NEARBY_BEHIND_M",
]

LOOKAHEAD_M = 30.0
"""Stretch of road ahead of the ego over which ``SceneFacts.curvature_ahead_1pm`` is averaged."""
LEADER_RANGE_M = 60.0
"""A car in the ego's lane counts as its leader within this straight-line distance."""
NEARBY_AHEAD_M, NEARBY_BEHIND_M = 30.0, 6.0
"""Cars in other lanes count as ``cars_left`` / ``cars_right`` between these distances along the heading."""


@dataclass(frozen=True)
class SceneFacts:
    """Ground truth of the scene around the ego this step, as an ideal observer of the camera would state it.

    The ``template`` captioner writes its words from these (never from ``offset_m``, which belongs
    to the PID channel); the ``template`` safety scorer reads the risk terms. Left and right are
    the ego's, in its direction of travel.
    """

    step: int  # policy steps since the reset
    lanes: int
    lane_width_m: float
    ego_lane: int  # the ego's assigned lane, 0 = leftmost
    curvature_ahead_1pm: float  # mean of the road's curvature over the next stretch, right turns +
    leader_gap_m: float  # bumper to bumper to the nearest car ahead in the ego's lane; inf when none
    leader_closing_mps: float  # ego speed minus the leader's (> 0: closing in); 0 when none
    cars_left: int  # vehicles in lanes left of the ego's lane, around the ego
    cars_right: int
    guardrails: bool
    lighting: str  # day | dusk | night
    weather: str  # clear | rain | fog
    marking_wear: float  # fraction of the paint missing
    offset_m: float  # signed distance to the lane centre, right + (safety template only)
    lidar_min_m: float  # shortest LiDAR range this step

    @property
    def time_to_collision_s(self) -> float:
        """Gap over closing speed to the leader; inf when there is none or it is not closing in."""
        if self.leader_closing_mps <= 0.0 or not math.isfinite(self.leader_gap_m):
            return math.inf
        return max(self.leader_gap_m, 0.0) / self.leader_closing_mps

    def mirrored(self) -> SceneFacts:
        """The facts of the left-right mirrored scene (what the mirrored camera frame shows)."""
        return replace(
            self,
            ego_lane=self.lanes - 1 - self.ego_lane,
            curvature_ahead_1pm=-self.curvature_ahead_1pm,
            cars_left=self.cars_right,
            cars_right=self.cars_left,
            offset_m=-self.offset_m,
        )


def traffic_facts(
    ego, others: list, boxes: np.ndarray, lanes: np.ndarray, ego_lane: int
) -> tuple[float, float, int, int]:
    """``(leader_gap_m, leader_closing_mps, cars_left, cars_right)`` of :class:`SceneFacts`.

    :param ego: the ego vehicle; ``others`` every other vehicle, whose rows ``boxes`` holds
        (``[x, y, heading, length_m, width_m]``) and whose lanes, numbered from the left like
        ``ego_lane``, ``lanes`` holds. Distances are straight lines from the ego's centre.
    """
    gap_m, closing_mps, left, right = math.inf, 0.0, 0, 0
    if others:
        delta = boxes[:, :2] - ego.position
        along = delta @ np.array([math.cos(ego.heading), math.sin(ego.heading)])
        distance = np.hypot(delta[:, 0], delta[:, 1])
        ahead = (lanes == ego_lane) & (along > 0) & (distance < LEADER_RANGE_M)
        if ahead.any():
            nearest = int(np.flatnonzero(ahead)[np.argmin(distance[ahead])])
            gap_m = float(distance[nearest] - (ego.LENGTH + boxes[nearest, 3]) / 2)
            closing_mps = float(ego.speed - others[nearest].speed)
        nearby = (along < NEARBY_AHEAD_M) & (along > -NEARBY_BEHIND_M)
        left = int(np.count_nonzero(nearby & (lanes < ego_lane)))
        right = int(np.count_nonzero(nearby & (lanes > ego_lane)))
    return gap_m, closing_mps, left, right


class SceneObserver:
    """Builds a step's :class:`SceneFacts` for one scenario's road.

    :param scenario: the road's lanes, guardrails and the conditions the facts state.
    :param lane_starts_m: (lanes, pieces + 1) arc length where each lane's piece starts.
    :param geometry: the road's sampled centre line.
    """

    def __init__(self, scenario: Scenario, lane_starts_m: np.ndarray, geometry: RoadGeometry):
        self.scenario = scenario
        self.lane_starts_m = lane_starts_m
        self.geometry = geometry
        # Centre-line arc length where each piece starts (lanes sit symmetrically about it) and its
        # unwrapped heading, for the curvature of the road ahead.
        self._centre_starts_m = lane_starts_m.mean(axis=0)
        self._centre_heading = np.unwrap(geometry.centerline_heading)

    def curvature_ahead_1pm(self, ego_lane: int, piece: int, lane_s_m: float) -> float:
        """Mean curvature of the road centre line over the next LOOKAHEAD_M (heading change / distance)."""
        lane_length = self.lane_starts_m[ego_lane, piece + 1] - self.lane_starts_m[ego_lane, piece]
        centre_length = self._centre_starts_m[piece + 1] - self._centre_starts_m[piece]
        s_m = self._centre_starts_m[piece] + lane_s_m * centre_length / max(lane_length, 1e-9)
        end_m = min(s_m + LOOKAHEAD_M, self.geometry.length_m)
        if end_m - s_m < 1.0:
            return 0.0
        centre_s = self.geometry.centerline_s
        turn = np.interp(end_m, centre_s, self._centre_heading) - np.interp(s_m, centre_s, self._centre_heading)
        return float(turn / (end_m - s_m))

    def facts(
        self,
        *,
        step: int,
        ego,
        others: list,
        boxes: np.ndarray,
        ego_lane: int,
        piece: int,
        lane_s_m: float,
        offset_m: float,
        lidar_min_m: float,
    ) -> SceneFacts:
        """The facts of one step. Distances are straight lines from the ego's centre.

        :param ego: the ego vehicle; ``others`` every other vehicle, whose rows ``boxes`` holds
            (``[x, y, heading, length_m, width_m]``).
        :param piece: the ego's lane piece and ``lane_s_m`` its arc length on it.
        """
        sc = self.scenario
        lanes = np.array([v.lane_index[2] for v in others], dtype=int)
        gap_m, closing_mps, left, right = traffic_facts(ego, others, boxes, lanes, ego_lane)
        return SceneFacts(
            step=step,
            lanes=sc.road.lanes,
            lane_width_m=sc.road.lane_width_m,
            ego_lane=ego_lane,
            curvature_ahead_1pm=self.curvature_ahead_1pm(ego_lane, piece, lane_s_m),
            leader_gap_m=gap_m,
            leader_closing_mps=closing_mps,
            cars_left=left,
            cars_right=right,
            guardrails=sc.road.guardrails,
            lighting=sc.conditions.lighting,
            weather=sc.conditions.weather,
            marking_wear=sc.conditions.marking_wear,
            offset_m=offset_m,
            lidar_min_m=lidar_min_m,
        )
