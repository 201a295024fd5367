"""The vectorised closest-lane look-up gives highway-env's answer, ties and heading-free calls included."""

import numpy as np
import pytest
from highway_env.road.lane import SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from lkbench.lane_lookup import LaneLookupNetwork
from lkbench.road import build_network
from lkbench.scenario import load_scenario


def highway_env_answer(network, position, heading):
    return RoadNetwork.get_closest_lane_index(network, position, heading)


@pytest.mark.parametrize("scenario", ["curved-traffic", "fog-worn-markings"])
def test_same_lane_as_highway_env_on_and_off_the_road(scenario):
    network = build_network(load_scenario(scenario))
    assert isinstance(network, LaneLookupNetwork)
    rng = np.random.default_rng(1)
    checked = 0
    for ends in network.graph.values():
        for lanes in ends.values():
            for lane in lanes:
                # piece ends (ties between consecutive pieces), inside, before and past each piece
                for s in np.concatenate([[0.0, lane.length], rng.uniform(-6.0, lane.length + 6.0, 12)]):
                    centre = lane.position(s, 0.0)
                    for position, heading in [
                        (centre, lane.heading_at(s)),
                        (centre, None),
                        (lane.position(s, rng.uniform(-9, 9)), lane.heading_at(s) + rng.uniform(-3, 3)),
                    ]:
                        assert network.get_closest_lane_index(position, heading) == highway_env_answer(
                            network, position, heading
                        )
                        checked += 1
    assert checked > 500


def test_exact_tie_goes_to_the_first_lane_like_highway_env():
    network = LaneLookupNetwork()
    for start, end in [("a", "b"), ("b", "c")]:
        offset = 0.0 if start == "a" else 50.0
        for lateral in (0.0, 4.0):
            network.add_lane(start, end, StraightLane([offset, lateral], [offset + 50.0, lateral]))
    # halfway between the two lanes of the first piece: equal distances, highway-env takes lane 0
    assert network.get_closest_lane_index(np.array([20.0, 2.0]), 0.0) == ("a", "b", 0)
    # the joint of the two pieces on lane 1: equal distances, the first piece wins
    assert network.get_closest_lane_index(np.array([50.0, 4.0]), 0.0) == ("a", "b", 1)


def test_a_lane_added_after_a_look_up_is_seen():
    network = LaneLookupNetwork()
    for lateral in (0.0, 4.0, 8.0, 12.0):
        network.add_lane("a", "b", StraightLane([0.0, lateral], [100.0, lateral]))
    point = np.array([50.0, 30.0])
    assert network.get_closest_lane_index(point, 0.0) == ("a", "b", 3)
    network.add_lane("a", "b", StraightLane([0.0, 30.0], [100.0, 30.0]))
    assert network.get_closest_lane_index(point, 0.0) == ("a", "b", 4)


def test_other_lane_types_use_highway_envs_loop():
    network = LaneLookupNetwork()
    for lateral in (0.0, 4.0, 8.0):
        network.add_lane("a", "b", StraightLane([0.0, lateral], [100.0, lateral]))
    network.add_lane("a", "b", SineLane([0.0, 20.0], [100.0, 20.0], amplitude=3.0, pulsation=0.1, phase=0.0))
    for position in ([50.0, 19.0], [10.0, 3.0], [90.0, 9.0]):
        point = np.array(position)
        assert network.get_closest_lane_index(point, 0.1) == highway_env_answer(network, point, 0.1)


def test_the_lanes_of_vehicles_moving_together_are_those_each_would_look_up_alone():
    from highway_env.vehicle.kinematics import Vehicle

    from lkbench.traffic_road import TrafficRoad

    network = build_network(load_scenario("curved-traffic"))
    rng = np.random.default_rng(3)
    lanes = [lane for ends in network.graph.values() for lanes in ends.values() for lane in lanes]
    moved = 0
    for _ in range(20):
        road = TrafficRoad(network)
        for lane in rng.choice(len(lanes), 8):
            s = rng.uniform(0, lanes[lane].length)
            heading = lanes[lane].heading_at(s) + rng.uniform(-0.3, 0.3)
            vehicle = Vehicle(road, lanes[lane].position(s, rng.uniform(-3, 3)), heading, rng.uniform(0, 15))
            vehicle.action = {"steering": rng.uniform(-0.5, 0.5), "acceleration": 0.0}
            road.vehicles.append(vehicle)
        before = [vehicle.lane_index for vehicle in road.vehicles]
        with network.lanes_after_moving(road.vehicles):  # asked about while they move: the lane before the move
            assert network.get_closest_lane_index(road.vehicles[0].position, 0.0) == before[0]
            assert network.get_closest_lane_index(road.vehicles[0].position.copy(), 0.0) == highway_env_answer(
                network, road.vehicles[0].position, 0.0
            )  # not a moving vehicle's position: answered at once
        road.step(1.0)  # long steps, so that lanes change
        for vehicle, was in zip(road.vehicles, before):
            alone = highway_env_answer(network, vehicle.position, vehicle.heading)
            assert vehicle.lane_index == alone and vehicle.lane is network.get_lane(alone)
            moved += was != alone
    assert moved > 10
