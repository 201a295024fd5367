"""Road geometry with known answers: chained pieces, arcs up to 360 degrees, offsets read back."""

import math

import numpy as np
import pytest
from highway_env.road.lane import CircularLane
from highway_env.utils import wrap_to_pi

from lkbench import road as roads
from lkbench.scenario import scenario_from_dict


def scenario(segments, lanes=2, width=4.0, **extra):
    return scenario_from_dict(
        {"name": "t", "road": {"lanes": lanes, "lane_width_m": width, "segments": segments}, **extra}
    )


LOOP = [
    {"straight": {"length_m": 20}},
    {"arc": {"radius_m": 40, "angle_deg": 360, "direction": "right"}},
    {"straight": {"length_m": 20}},
]


def lanes_in_order(network, lane):
    return [network.get_lane(roads.segment_nodes(i) + (lane,)) for i in range(len(network.graph))]


def test_arcs_over_90_degrees_are_split_and_chain_continuously():
    sc = scenario(LOOP, lanes=3)
    network = roads.build_network(sc)
    assert len(network.graph) == 1 + 4 + 1  # the 360-degree arc becomes four 90-degree pieces
    for lane in range(3):
        pieces = lanes_in_order(network, lane)
        for a, b in zip(pieces, pieces[1:]):
            assert np.allclose(a.position(a.length, 0), b.position(0, 0), atol=1e-9)
            assert abs(wrap_to_pi(a.heading_at(a.length) - b.heading_at(0))) < 1e-9
    # A full circle returns to the same point, heading unchanged.
    last_arc = lanes_in_order(network, 1)[4]
    assert np.allclose(last_arc.position(last_arc.length, 0), [20.0, 0.0], atol=1e-9)
    assert abs(wrap_to_pi(last_arc.heading_at(last_arc.length))) < 1e-9


@pytest.mark.parametrize("direction", ["left", "right"])
@pytest.mark.parametrize("angle", [30, 90, 180, 270, 360])
def test_offset_reads_back_on_arcs(direction, angle):
    sc = scenario([{"arc": {"radius_m": 50, "angle_deg": angle, "direction": direction}}])
    network = roads.build_network(sc)
    pieces_checked = 0
    for lane in range(2):
        for piece in lanes_in_order(network, lane):
            pieces_checked += 1
            assert isinstance(piece, CircularLane) and piece.length > 0
            for s in np.linspace(0, piece.length, 7):
                for offset in (-1.5, -0.4, 0.0, 0.9):
                    xy = piece.position(s, offset)
                    found, _ = roads.lane_of(network, xy, piece.heading_at(s), lane)
                    s_back, offset_back = found.local_coordinates(xy)
                    assert offset_back == pytest.approx(offset, abs=1e-9)
    assert pieces_checked == 2 * math.ceil(angle / 90)  # arcs over 90 degrees are split into 90-degree pieces


def test_lane_centres_and_radii_follow_the_lane_width():
    sc = scenario([{"arc": {"radius_m": 60, "angle_deg": 90, "direction": "left"}}], lanes=2, width=5.0)
    network = roads.build_network(sc)
    inner = network.get_lane(("0", "1", 0))  # left lane on a left turn: the inner one
    outer = network.get_lane(("0", "1", 1))
    assert inner.radius == pytest.approx(57.5) and outer.radius == pytest.approx(62.5)
    # Positive lateral is to the right: lane 1 sits 5 m to the right of lane 0.
    assert np.allclose(inner.position(0, 5.0), outer.position(0, 0.0))
    # A right turn heads +y (down on screen) from +x.
    right = roads.build_network(scenario([{"arc": {"radius_m": 60, "angle_deg": 90, "direction": "right"}}]))
    lane = right.get_lane(("0", "1", 0))
    assert lane.heading_at(lane.length) == pytest.approx(math.pi / 2)


def test_geometry_markings_boundaries_and_wear():
    sc = scenario([{"straight": {"length_m": 90}}], lanes=3, width=4.0)
    geometry = roads.build_geometry(sc)
    assert geometry.road_half_width_m == pytest.approx(3 * 4.0 / 2 + 1.5)  # the default 1.5 m shoulder
    continuous = geometry.marking_segments[geometry.marking_continuous]
    striped = geometry.marking_segments[~geometry.marking_continuous]
    assert set(np.round(continuous[:, 1], 6)) == {-6.0, 6.0}  # outer lines at the road edges
    assert set(np.round(striped[:, 1], 6)) == {-2.0, 2.0}  # dashes between lanes
    dash_lengths = np.hypot(striped[:, 2] - striped[:, 0], striped[:, 3] - striped[:, 1])
    assert np.allclose(dash_lengths, roads.DASH_ON_M) and len(striped) == 2 * 10
    assert set(np.round(geometry.boundary_segments[:, 1], 6)) == {-7.5, 7.5}
    worn = roads.build_geometry(
        scenario([{"straight": {"length_m": 90}}], lanes=3, conditions={"marking_wear": 0.5}), wear_seed=1
    )
    assert 0.3 < len(worn.marking_segments) / len(geometry.marking_segments) < 0.7


def test_start_poses_cyclic_is_a_shuffled_cycle_and_random_is_seeded():
    sc = scenario(LOOP)
    poses = roads.start_poses(sc)
    assert len(poses) == 2 * 3 * 3
    first_pass = [roads.cyclic_start(sc, k, seed=7) for k in range(len(poses))]
    assert sorted(map(repr, first_pass)) == sorted(map(repr, poses))  # every pose once per pass
    assert first_pass == [roads.cyclic_start(sc, k, seed=7) for k in range(len(poses))]
    assert first_pass != [roads.cyclic_start(sc, k, seed=8) for k in range(len(poses))]
    a = roads.random_start(sc, np.random.default_rng(3))
    assert a == roads.random_start(sc, np.random.default_rng(3))
    assert abs(a.lateral_m) <= 0.4 and abs(a.heading_rad) <= 0.05 and a.lane in (0, 1)
