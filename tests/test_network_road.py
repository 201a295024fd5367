"""The road lkbench's sensors derive from a highway-env network: kerbs, markings, lane order, curvature, errors."""

import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np
import pytest
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from lkbench.network_road import RoadUnavailable, derive_road, lane_coordinates, lane_points


def racetrack_network() -> RoadNetwork:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # racetrack-v0 has a newer version
        return gym.make("racetrack-v0").unwrapped.road.network


def distance_to_segments(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Shortest distance of each point to any of the (S, 4) segments."""
    a, b = segments[None, :, :2], segments[None, :, 2:]
    p = points[:, None, :]
    t = np.clip(((p - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * (b - a) - p, axis=-1).min(axis=1)


def test_a_straight_road_has_kerbs_at_its_outer_edges_and_paint_from_its_line_types():
    road = derive_road(RoadNetwork.straight_road_network(3, length=200.0))  # lanes 4 m wide at y = 0, 4, 8
    kerbs = road.geometry.boundary_segments
    assert set(np.round(kerbs[:, [1, 3]].ravel(), 9)) == {-2.0, 10.0}
    assert kerbs[:, [0, 2]].min() == 0.0 and kerbs[:, [0, 2]].max() == 200.0
    assert len(kerbs) == 2 * 200  # both edges, in 1 m pieces, nothing between the lanes
    paint = road.geometry.marking_segments
    continuous = road.geometry.marking_continuous
    assert set(np.round(paint[continuous][:, 1], 9)) == {-2.0, 10.0}
    assert set(np.round(paint[~continuous][:, 1], 9)) == {2.0, 6.0}  # striped: lane 0's and 1's right lines
    line = paint[~continuous & np.isclose(paint[:, 1], 2.0)]
    assert np.allclose(line[:, 0], np.arange(0.0, 200.0, 9.0))  # 3 m dashes every 9 m
    assert np.allclose(line[:, 2] - line[:, 0], [3.0] * 22 + [2.0])  # the last one cut by the lane's end
    assert road.lane_order == {("0", "1", 0): 0, ("0", "1", 1): 1, ("0", "1", 2): 2}
    assert road.road_lanes == {("0", "1"): 3} and road.geometry.lane_width_m == 4.0


def test_the_lane_order_comes_from_the_geometry_not_the_ids():
    network = RoadNetwork()
    for y in (8.0, 4.0, 0.0):  # lane 0 is the rightmost
        network.add_lane("a", "b", StraightLane([0.0, y], [50.0, y], line_types=(LineType.NONE, LineType.NONE)))
    road = derive_road(network)
    assert road.lane_order == {("a", "b", 0): 2, ("a", "b", 1): 1, ("a", "b", 2): 0}
    assert len(road.geometry.marking_segments) == 0  # no line types, no paint


def test_racetrack_kerbs_run_along_the_outer_edges_and_never_between_the_lanes():
    network = racetrack_network()
    road = derive_road(network)
    kerbs = road.geometry.boundary_segments
    roads_checked = 0
    for start, ends in network.graph.items():
        for end, (left, right) in ends.items():  # two lanes each, lane 0 on the left
            roads_checked += 1
            along = np.linspace(0.1, 0.9, 9)
            between = lane_points(left, along * left.length, left.width / 2)
            outside = np.concatenate(
                [lane_points(left, along * left.length, -left.width / 2), lane_points(right, along * right.length, 2.5)]
            )
            assert distance_to_segments(between, kerbs).min() > 2.0, (start, end)
            assert distance_to_segments(outside, kerbs).max() < 0.05, (start, end)
    assert roads_checked == 9  # racetrack-v0: 9 roads of 2 lanes


def test_vectorised_lane_points_and_coordinates_are_highway_envs():
    network = racetrack_network()
    rng = np.random.default_rng(0)
    lanes = [lane for ends in network.graph.values() for lanes in ends.values() for lane in lanes]
    assert len(lanes) == 18  # racetrack-v0: 9 roads of 2 lanes
    for lane in lanes:
        assert type(lane) in (StraightLane, CircularLane)
        s = rng.uniform(0.0, lane.length, 20)
        lateral = rng.uniform(-2.5, 2.5, 20)
        points = lane_points(lane, s, lateral)
        assert np.allclose(points, [lane.position(a, b) for a, b in zip(s, lateral)], atol=1e-9)
        along, across = lane_coordinates(lane, points)
        assert np.allclose(along, s, atol=1e-9) and np.allclose(across, lateral, atol=1e-9)


def test_the_curvature_ahead_follows_the_lane_into_the_next_road():
    road = derive_road(racetrack_network())
    straight = road.network.get_lane(("a", "b", 0))
    # 10 m of straight, then 20 m of the left arc of radius 20 m: -1 rad over 30 m.
    assert road.curvature_ahead_1pm(("a", "b", 0), straight.length - 10.0) == pytest.approx(-1.0 / 30.0)
    assert road.curvature_ahead_1pm(("b", "c", 0), 0.0) == pytest.approx(-1.0 / 20.0)
    assert road.curvature_ahead_1pm(("b", "c", 1), 0.0) == pytest.approx(-1.0 / 25.0)
    dead_end = derive_road(RoadNetwork.straight_road_network(2, length=100.0))
    assert dead_end.curvature_ahead_1pm(("0", "1", 0), 99.5) == 0.0  # half a metre left before the end


def test_marking_wear_removes_pieces_reproducibly():
    network = RoadNetwork.straight_road_network(3, length=300.0)
    full = len(derive_road(network).geometry.marking_segments)
    worn = derive_road(network, marking_wear=0.5).geometry.marking_segments
    assert 0.4 * full < len(worn) < 0.6 * full
    assert np.array_equal(worn, derive_road(network, marking_wear=0.5).geometry.marking_segments)


class _WidthlessLane(StraightLane):
    """A lane type that cannot say how wide it is."""

    def width_at(self, longitudinal: float) -> float:
        return AbstractLane.width_at(self, longitudinal)


def test_a_road_that_lacks_a_piece_is_refused_naming_it():
    with pytest.raises(RoadUnavailable, match="road network: no lanes"):
        derive_road(RoadNetwork())
    network = RoadNetwork()
    network.add_lane("a", "b", _WidthlessLane([0.0, 0.0], [50.0, 0.0]))
    with pytest.raises(RoadUnavailable, match=r"lane \('a', 'b', 0\) \(_WidthlessLane\): no position\(\)"):
        derive_road(network)
    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [50.0, 0.0], width=0.0))
    with pytest.raises(RoadUnavailable, match=r"lane \('a', 'b', 0\) \(StraightLane\): width 0 m"):
        derive_road(network)
    network = RoadNetwork()
    with np.errstate(invalid="ignore"):  # highway-env divides by the infinite length
        network.add_lane("a", "b", StraightLane([0.0, 0.0], [math.inf, 0.0]))
    with pytest.raises(RoadUnavailable, match="length inf"):
        derive_road(network)
