"""The pseudo-LiDAR against scenes with hand-computed ranges, symmetries and a brute-force caster."""

import math

import numpy as np
import pytest

from lkbench.scenario import Lidar
from lkbench.sensors.lidar import LidarScanner, normalise, vehicle_edges

# 181 beams over 181 deg put beam i at exactly (i - 90) deg: beam 90 straight ahead, 180 to the right.
ODD = LidarScanner(Lidar(beams=181, fov_deg=181.0, range_m=80.0))
PAPER = LidarScanner(Lidar())  # 180 beams over 180 deg, 80 m
NO_SEGMENTS = np.zeros((0, 4))
ORIGIN = np.zeros(2)


def car(x: float, y: float, heading: float = 0.0, length: float = 5.0, width: float = 2.0) -> list[float]:
    return [x, y, heading, length, width]


def test_beam_angles_run_left_to_right_and_mirror_exactly():
    angles = np.degrees(PAPER.angles_rad)
    assert angles[0] == pytest.approx(-89.5) and angles[-1] == pytest.approx(89.5)
    assert np.allclose(np.diff(angles), 1.0)
    assert np.array_equal(PAPER.angles_rad[::-1], -PAPER.angles_rad)
    assert np.degrees(ODD.angles_rad[90]) == 0.0


def test_vehicle_straight_ahead_is_seen_at_its_rear_edge():
    ranges = ODD.scan(ORIGIN, 0.0, NO_SEGMENTS, np.array([car(20.0, 0.0)]))
    assert ranges[90] == pytest.approx(17.5)  # centre 20 m ahead, 5 m long
    # With the paper's even beam count the two centre beams sit at -+0.5 deg.
    ranges = PAPER.scan(ORIGIN, 0.0, NO_SEGMENTS, np.array([car(20.0, 0.0)]))
    assert ranges[89] == pytest.approx(17.5 / math.cos(math.radians(0.5)), rel=1e-6)
    assert ranges[90] == ranges[89]


def test_parallel_guardrail_on_the_right():
    rail = np.array([[-200.0, 3.0, 200.0, 3.0]])  # y > 0 is the car's right at heading 0
    ranges = ODD.scan(ORIGIN, 0.0, rail)
    assert ranges[180] == pytest.approx(3.0)  # the 90 deg right beam
    for a_deg in (10, 30, 60, 80):  # a measured from the right perpendicular
        assert ranges[180 - a_deg] == pytest.approx(3.0 / math.cos(math.radians(a_deg)), rel=1e-6)
    # Beyond 80 m the rail is out of range; left and straight-ahead beams never reach it.
    far = 90 + np.arange(1, 3)  # 1 and 2 deg right: 3 / sin(a) > 80 m
    assert np.all(ranges[far] == 80.0)
    assert np.all(ranges[:91] == 80.0)


def test_nothing_in_range_gives_range_m():
    far_wall = np.array([[100.0, -50.0, 100.0, 50.0]])
    for segments, vehicles in ((far_wall, None), (NO_SEGMENTS, None), (NO_SEGMENTS, np.zeros((0, 5)))):
        ranges = PAPER.scan(ORIGIN, 0.0, segments, vehicles)
        assert ranges.dtype == np.float32 and ranges.shape == (180,)
        assert np.all(ranges == 80.0)


def test_vehicle_behind_is_not_seen():
    assert np.all(PAPER.scan(ORIGIN, 0.0, NO_SEGMENTS, np.array([car(-10.0, 0.0)])) == 80.0)


def _scene() -> tuple[np.ndarray, np.ndarray]:
    rails = np.array([[-50.0, -2.0, 60.0, -2.5], [-50.0, 5.0, 40.0, 4.0], [40.0, 4.0, 70.0, 12.0]])
    vehicles = np.array([car(15.0, 1.5, 0.1), car(30.0, -6.0, -0.4), car(8.0, 20.0, 1.2, 4.0, 1.8)])
    return rails, vehicles


def _mirror(rails: np.ndarray, vehicles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rails, vehicles = rails.copy(), vehicles.copy()
    rails[:, [1, 3]] *= -1
    vehicles[:, [1, 2]] *= -1
    return rails, vehicles


def test_left_right_mirror_of_the_scene_reverses_the_scan_exactly():
    rails, vehicles = _scene()
    ranges = PAPER.scan(ORIGIN, 0.0, rails, vehicles)
    mirrored = PAPER.scan(ORIGIN, 0.0, *_mirror(rails, vehicles))
    assert np.array_equal(mirrored, ranges[::-1])
    assert (ranges < 80.0).sum() > 60  # the scene is not trivially empty
    symmetric = PAPER.scan(ORIGIN, 0.0, np.array([[-10.0, -3.0, 90.0, -3.0], [-10.0, 3.0, 90.0, 3.0]]))
    assert np.array_equal(symmetric, symmetric[::-1])


def _rotate(rails: np.ndarray, vehicles: np.ndarray, angle: float, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    rails = np.concatenate([rails[:, :2] @ rot.T, rails[:, 2:] @ rot.T], axis=1) + np.tile(shift, 2)
    vehicles = vehicles.copy()
    vehicles[:, :2] = vehicles[:, :2] @ rot.T + shift
    vehicles[:, 2] += angle
    return rails, vehicles


@pytest.mark.parametrize("angle", [0.7, -2.1, math.pi])
def test_rotated_and_moved_scene_with_rotated_heading_gives_the_same_scan(angle):
    rails, vehicles = _scene()
    ranges = PAPER.scan(ORIGIN, 0.0, rails, vehicles)
    shift = np.array([123.0, -45.0])
    moved = PAPER.scan(shift, angle, *_rotate(rails, vehicles, angle, shift))
    np.testing.assert_allclose(moved, ranges, atol=1e-4)
    # Mirroring about the car's own axis still reverses the scan in any pose (up to rounding).
    mirrored = PAPER.scan(shift, angle, *_rotate(*_mirror(rails, vehicles), angle, shift))
    np.testing.assert_allclose(mirrored, ranges[::-1], atol=1e-4)


def _brute_force(scanner: LidarScanner, origin: np.ndarray, heading: float, segments: np.ndarray) -> np.ndarray:
    """Every beam against every segment, in world coordinates."""
    angles = heading + scanner.angles_rad
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)[:, None, :]
    p = (segments[:, :2] - origin)[None]
    e = (segments[:, 2:] - segments[:, :2])[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
        t = (p[..., 0] * e[..., 1] - p[..., 1] * e[..., 0]) / denom
        u = (p[..., 0] * d[..., 1] - p[..., 1] * d[..., 0]) / denom
    t = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
    return np.minimum(t.min(axis=1), scanner.range_m)


@pytest.mark.parametrize("lidar", [Lidar(), Lidar(beams=360, fov_deg=360), Lidar(beams=37, fov_deg=90, range_m=30)])
def test_matches_brute_force_on_random_scenes(lidar):
    scanner = LidarScanner(lidar)
    rng = np.random.default_rng(3)
    for _ in range(30):
        start = rng.uniform(-60, 60, (300, 2))
        segments = np.concatenate([start, start + rng.uniform(-3, 3, (300, 2))], axis=1)
        vehicles = np.column_stack(
            [rng.uniform(-30, 30, (6, 2)), rng.uniform(-np.pi, np.pi, 6), np.full(6, 5.0), np.full(6, 2.0)]
        )
        origin, heading = rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)
        expected = _brute_force(scanner, origin, heading, np.concatenate([segments, vehicle_edges(vehicles)]))
        np.testing.assert_allclose(scanner.scan(origin, heading, segments, vehicles), expected, atol=1e-4)


def test_vehicle_edges_are_the_rectangle_outline():
    edges = vehicle_edges(np.array([car(10.0, 2.0, 0.0, 4.0, 2.0)]))
    assert edges.shape == (4, 4)
    corners = {tuple(row) for row in edges[:, :2].round(9)}
    assert corners == {(12.0, 1.0), (12.0, 3.0), (8.0, 3.0), (8.0, 1.0)}
    np.testing.assert_allclose(edges[:, 2:], np.roll(edges[:, :2], -1, axis=0))


def test_normalise_maps_to_unit_interval():
    out = normalise(np.array([0.0, 40.0, 80.0, 100.0]), 80.0)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [0.0, 0.5, 1.0, 1.0])
