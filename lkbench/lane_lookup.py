"""The lane closest to a pose, over every lane piece at once: highway-env's look-up, vectorised.

highway-env's ``RoadNetwork.get_closest_lane_index`` evaluates ``distance_with_heading`` lane by
lane in Python, and every vehicle calls it every simulation substep: on ``curved-traffic`` it was
the largest single cost of an environment step. :class:`LaneLookupNetwork` evaluates the same
distance for all straight and circular lanes in a few numpy operations and returns the same
index. Rounding can differ from highway-env's scalar arithmetic in the last bits, so where the
best lanes are within :data:`TIE_M` of each other, highway-env's own per-lane distance decides
between them, and the answer is always the one highway-env would give. While the road moves its
vehicles (:meth:`LaneLookupNetwork.lanes_after_moving`), their look-ups are answered together after
the last one has moved, one array operation for all of them.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

__all__ = ["LaneLookupNetwork", "TIE_M", "VECTORISED_FROM_LANES"]

TIE_M = 1e-6
"""Distances closer than this to the best are re-checked lane by lane (rounding is ~1e-13 m)."""
VECTORISED_FROM_LANES = 4
"""Below this many lane pieces highway-env's loop is as fast
(here: 3 pieces 11 us either way, 16 pieces 26 vs 66 us)."""


def _wrap_to_pi(angle: np.ndarray) -> np.ndarray:
    return ((angle + np.pi) % (2 * np.pi)) - np.pi


@dataclass(frozen=True)
class _LaneTable:
    """Every lane of the network as arrays, in the network's own iteration order."""

    indexes: list[LaneIndex]
    lanes: list[AbstractLane]
    straight: np.ndarray  # (a,) slots of the straight lanes in ``indexes``
    straight_length: np.ndarray  # (a,)
    start: np.ndarray  # (a, 2)
    direction: np.ndarray  # (a, 2)
    direction_lateral: np.ndarray  # (a, 2)
    straight_heading: np.ndarray  # (a,)
    circular: np.ndarray  # (b,) slots of the circular lanes
    circular_length: np.ndarray  # (b,)
    center: np.ndarray  # (b, 2)
    radius: np.ndarray  # (b,)
    start_phase: np.ndarray  # (b,)
    turn: np.ndarray  # (b,) +1 clockwise, -1 counter-clockwise

    @classmethod
    def of(cls, network: RoadNetwork) -> _LaneTable | None:
        """The table; None for fewer than VECTORISED_FROM_LANES lanes or a lane neither straight nor circular."""
        indexes, lanes = [], []
        for start, ends in network.graph.items():
            for end, lane_list in ends.items():
                for lane_id, lane in enumerate(lane_list):
                    indexes.append((start, end, lane_id))
                    lanes.append(lane)
        if len(lanes) < VECTORISED_FROM_LANES or any(type(lane) not in (StraightLane, CircularLane) for lane in lanes):
            return None
        straight = [i for i, lane in enumerate(lanes) if type(lane) is StraightLane]
        circular = [i for i, lane in enumerate(lanes) if type(lane) is CircularLane]

        def stack(slots: list[int], attribute: str) -> np.ndarray:
            return np.array([getattr(lanes[i], attribute) for i in slots], dtype=float)

        return cls(
            indexes=indexes,
            lanes=lanes,
            straight=np.array(straight, dtype=int),
            straight_length=stack(straight, "length"),
            start=stack(straight, "start").reshape(-1, 2),
            direction=stack(straight, "direction").reshape(-1, 2),
            direction_lateral=stack(straight, "direction_lateral").reshape(-1, 2),
            straight_heading=stack(straight, "heading"),
            circular=np.array(circular, dtype=int),
            circular_length=stack(circular, "length"),
            center=stack(circular, "center").reshape(-1, 2),
            radius=stack(circular, "radius"),
            start_phase=stack(circular, "start_phase"),
            turn=stack(circular, "direction"),
        )

    def distances(self, x: Any, y: Any, heading: Any) -> np.ndarray:
        """highway-env's ``distance_with_heading`` (weight 1) to every lane: from one point (``x``, ``y`` and
        ``heading`` floats, ``heading`` None for no heading term), shape (lanes,); or from p points (each a
        (p, 1) column), shape (p, lanes). One point as floats: numpy's scalar arithmetic costs least."""
        distance = np.empty((len(self.indexes),) if np.ndim(x) == 0 else (len(x), len(self.indexes)))
        if len(self.straight):
            dx, dy = x - self.start[:, 0], y - self.start[:, 1]
            along = dx * self.direction[:, 0] + dy * self.direction[:, 1]
            across = dx * self.direction_lateral[:, 0] + dy * self.direction_lateral[:, 1]
            distance[..., self.straight] = self._outside(
                along, across, self.straight_length, heading, self.straight_heading
            )
        if len(self.circular):
            dx, dy = x - self.center[:, 0], y - self.center[:, 1]
            phase = self.start_phase + _wrap_to_pi(np.arctan2(dy, dx) - self.start_phase)
            along = self.turn * (phase - self.start_phase) * self.radius
            across = self.turn * (self.radius - np.hypot(dx, dy))
            lane_heading = self.turn * along / self.radius + self.start_phase + np.pi / 2 * self.turn
            distance[..., self.circular] = self._outside(along, across, self.circular_length, heading, lane_heading)
        return distance

    def closest(self, x: Any, y: Any, heading: Any) -> list[LaneIndex]:
        """The lane highway-env's look-up picks for each point (as :meth:`distances` takes them)."""
        distance = self.distances(x, y, heading)
        if distance.ndim == 1:
            return [self._pick(distance, x, y, heading)]
        headings = [None] * len(distance) if heading is None else heading[:, 0].tolist()
        return [self._pick(row, x[i, 0], y[i, 0], headings[i]) for i, row in enumerate(distance)]

    def _pick(self, distance: np.ndarray, x: float, y: float, heading: float | None) -> LaneIndex:
        """The lane of the least ``distance`` (lanes,) from the point (x, y); lanes within rounding of it are
        decided by highway-env's own distance."""
        candidates = np.flatnonzero(distance <= distance.min() + TIE_M)
        if len(candidates) > 1:
            exact = [self.lanes[i].distance_with_heading(np.array([x, y]), heading) for i in candidates]
            return self.indexes[int(candidates[int(np.argmin(exact))])]
        return self.indexes[int(candidates[0])]

    @staticmethod
    def _outside(
        along: np.ndarray, across: np.ndarray, length: np.ndarray, heading: Any, lane_heading: np.ndarray
    ) -> np.ndarray:
        # |lateral| + how far before the start or past the end (at most one is positive) + heading error
        distance = np.abs(across) + np.maximum(np.maximum(along - length, -along), 0.0)
        if heading is not None:
            distance += np.abs(_wrap_to_pi(heading - lane_heading))
        return distance


class LaneLookupNetwork(RoadNetwork):
    """A highway-env ``RoadNetwork`` whose closest-lane look-up is vectorised (same answers).

    The lane table is built on the first look-up after the last ``add_lane``; small networks and
    those holding other lane types (sine, polyline) use highway-env's own loop.
    """

    def __init__(self) -> None:
        super().__init__()
        self._table: _LaneTable | None = None
        self._table_built = False
        # While vehicles move (lanes_after_moving): each one by its position array, and the look-ups it asked.
        self._moving: dict[int, Any] | None = None
        self._asked: list[tuple[Any, float]] = []

    def add_lane(self, _from: str, _to: str, lane: AbstractLane) -> None:
        super().add_lane(_from, _to, lane)
        self._table_built = False

    def _lane_table(self) -> _LaneTable | None:
        if not self._table_built:
            self._table, self._table_built = _LaneTable.of(self), True
        return self._table

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        table = self._lane_table()
        if table is None:
            return super().get_closest_lane_index(position, heading)
        moving = None if self._moving is None else self._moving.get(id(position))
        if moving is not None and heading is not None:
            self._asked.append((moving, float(heading)))
            return moving.lane_index  # for now: lanes_after_moving sets the answer once every vehicle has moved
        return table.closest(float(position[0]), float(position[1]), None if heading is None else float(heading))[0]

    @contextmanager
    def lanes_after_moving(self, vehicles: list) -> Iterator[None]:
        """Answer the lane look-ups of ``vehicles`` while they move all together, after the last one has moved.

        highway-env's ``Vehicle.step`` moves a vehicle and then looks up its closest lane, one vehicle after the
        other, each from its own position and heading alone. Within this block such a look-up (known by the
        vehicle's position array) returns the vehicle's lane before the move; on leaving it, every vehicle that
        asked gets the lane index and lane its own look-up would have given, computed for all at once. The road
        must not record history meanwhile (a recorded state would hold the lane before the move).
        """
        table = self._lane_table()
        if table is None or self._moving is not None:
            yield
            return
        self._moving, self._asked = {id(vehicle.position): vehicle for vehicle in vehicles}, []
        try:
            yield
            asked = self._asked
        finally:
            self._moving, self._asked = None, []
        if asked:
            xy = np.array([vehicle.position for vehicle, _ in asked], dtype=float).reshape(-1, 2)
            found = table.closest(xy[:, :1], xy[:, 1:], np.array([[heading] for _, heading in asked]))
            for (vehicle, _), lane_index in zip(asked, found):
                vehicle.lane_index, vehicle.lane = lane_index, self.get_lane(lane_index)
