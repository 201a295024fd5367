"""The vectorised neighbour search gives highway-env's answers, on the edges and in ties too."""

import numpy as np
import pytest
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from lkbench.env import LaneKeepingEnv
from lkbench.traffic_road import TrafficRoad


def _network(sine: bool = False) -> RoadNetwork:
    """Two lanes: a 100 m straight into a quarter circle of 40 m radius (or a sine lane), then a straight."""
    network = RoadNetwork()
    for lateral_m in (0.0, 4.0):
        network.add_lane("a", "b", StraightLane([0, lateral_m], [100, lateral_m], width=4.0))
        if sine:
            network.add_lane("b", "c", SineLane([100, lateral_m], [160, lateral_m], 2.0, 0.1, 0.0, width=4.0))
        else:
            radius_m = 40.0 - lateral_m
            network.add_lane("b", "c", CircularLane([100, 40], radius_m, -np.pi / 2, 0.0, width=4.0))
        network.add_lane("c", "d", StraightLane([140 - lateral_m, 40], [140 - lateral_m, 140], width=4.0))
    return network


def _roads(network: RoadNetwork, positions: np.ndarray) -> tuple[Road, TrafficRoad]:
    roads = (
        Road(network, neighbour_vehicles_connected_lanes=True),
        TrafficRoad(network, neighbour_vehicles_connected_lanes=True),
    )
    for road in roads:
        road.vehicles = [Vehicle(road, xy) for xy in positions]
    return roads


@pytest.mark.parametrize("sine", [False, True])
def test_the_same_front_and_rear_vehicles_as_highway_env(sine):
    rng = np.random.default_rng(0)
    network = _network(sine)
    lanes = [(start, end, lane_id) for start, end in (("a", "b"), ("b", "c"), ("c", "d")) for lane_id in (0, 1)]
    compared = found = 0
    for _ in range(40):
        # Points along the road and its surroundings, some exactly level with each other (a tie).
        positions = np.column_stack([rng.uniform(-10, 150, 12), rng.uniform(-6, 150, 12)])
        positions[1] = positions[0]
        slow, fast = _roads(network, positions)
        for k in range(len(positions)):
            for lane_index in lanes:
                want = slow.neighbour_vehicles(slow.vehicles[k], lane_index)
                got = fast.neighbour_vehicles(fast.vehicles[k], lane_index)
                assert [slow.vehicles.index(v) if v else None for v in want] == [
                    fast.vehicles.index(v) if v else None for v in got
                ]
                compared += 1
                found += sum(v is not None for v in got)
    assert compared == 40 * 12 * 6 and found > 500


def test_the_same_collisions_as_highway_env():
    rng = np.random.default_rng(1)
    network = _network()
    crashed = 0
    for _ in range(30):
        # A crowd on 30 m x 12 m: some pairs overlap, some are a step of travel apart, most are clear.
        positions = np.column_stack([rng.uniform(0, 30, 10), rng.uniform(-4, 8, 10)])
        slow, fast = _roads(network, positions)
        headings, speeds = rng.uniform(-np.pi, np.pi, 10), rng.uniform(0, 15, 10)
        for road in (slow, fast):
            for vehicle, heading, speed in zip(road.vehicles, headings, speeds):
                vehicle.heading, vehicle.speed = heading, speed
            road.step(0.1)
        for want, got in zip(slow.vehicles, fast.vehicles):
            assert (got.crashed, got.impact is None) == (want.crashed, want.impact is None)
            assert got.impact is None or np.array_equal(got.impact, want.impact)
            assert np.array_equal(got.position, want.position)
        crashed += sum(v.crashed for v in fast.vehicles)
    assert crashed > 20


def test_the_environment_searches_with_it():
    env = LaneKeepingEnv("curved-traffic")
    env.reset(seed=0)
    assert isinstance(env.road, TrafficRoad)
