"""The bird's-eye camera: geometry of the projection, what is drawn where, and the conditions."""

import math

import cv2
import numpy as np
import pytest

from lkbench.road import build_geometry, build_network, segment_nodes
from lkbench.scenario import Camera, Conditions, load_scenario
from lkbench.sensors.camera import (
    EGO_RGB,
    GUARDRAIL_RGB,
    POST_RGB,
    TRAFFIC_RGB,
    CameraRenderer,
    ego_pixel,
    world_to_pixel,
)
from lkbench.sensors.lane_detector import LaneDetector

STRAIGHT = load_scenario("straight-clear")
CURVED = load_scenario("curved-traffic")
CAR_M = (5.0, 2.0)
NO_TRAFFIC = np.zeros((0, 5))


def pose(scenario, piece: int, lane: int, s_m: float, lateral_m: float = 0.0) -> tuple[np.ndarray, float]:
    """World position and heading on highway-env's lane ``lane`` of road piece ``piece``."""
    lane_obj = build_network(scenario).get_lane(segment_nodes(piece) + (lane,))
    return lane_obj.position(s_m, lateral_m), lane_obj.heading_at(s_m)


def render(scenario, xy, heading, vehicles=NO_TRAFFIC, conditions=None, camera=None, geometry=None, seed=0):
    renderer = CameraRenderer(
        geometry or build_geometry(scenario), camera or scenario.camera, conditions or scenario.conditions
    )
    return renderer.render(xy, heading, CAR_M, vehicles, np.random.default_rng(seed))


def grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(float)


@pytest.mark.parametrize("size", [(96, 96), (224, 224), (64, 128)])
def test_image_shape_and_dtype(size):
    camera = Camera(width_px=size[0], height_px=size[1])
    xy, heading = pose(CURVED, 1, 0, 20.0)
    vehicles = np.array([[*pose(CURVED, 1, 1, 28.0)[0], heading, 5.0, 2.0]])
    image = render(CURVED, xy, heading, vehicles, camera=camera)
    assert image.shape == (size[1], size[0], 3) and image.dtype == np.uint8


def test_ego_pixel_is_the_centre_column_and_the_row_fraction():
    camera = Camera(width_px=96, height_px=96, ego_row_fraction=0.8)
    assert ego_pixel(camera) == pytest.approx((47.5, 76.3))


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_world_to_pixel_ahead_is_up_and_right_is_right(heading):
    camera = Camera()
    ego = np.array([12.0, -3.0])
    forward = np.array([math.cos(heading), math.sin(heading)])
    right = np.array([-math.sin(heading), math.cos(heading)])
    col0, row0 = ego_pixel(camera)
    pixels = world_to_pixel(np.stack([ego, ego + 10.0 * forward, ego + 3.0 * right]), ego, heading, camera)
    assert pixels[0] == pytest.approx((col0, row0))
    assert pixels[1] == pytest.approx((col0, row0 - 10.0 / camera.m_per_px))
    assert pixels[2] == pytest.approx((col0 + 3.0 / camera.m_per_px, row0))


def test_world_to_pixel_keeps_highway_env_right_curves_bending_right():
    xy, heading = pose(CURVED, 3, 0, 0.0)  # the start of a right-hand arc
    lane = build_network(CURVED).get_lane(segment_nodes(3) + (0,))
    ahead = world_to_pixel(np.array([lane.position(15.0, 0.0)]), xy, heading, CURVED.camera)[0]
    assert ahead[0] > ego_pixel(CURVED.camera)[0] + 3.0


def marking_column(row: np.ndarray, expected: float, half_window: int = 3) -> float:
    """Intensity-weighted centroid of a bright marking near ``expected`` in one grey row."""
    start = int(round(expected)) - half_window
    window = row[start : start + 2 * half_window + 1]
    weight = np.maximum(window - np.median(row), 0.0)
    return start + float((weight * np.arange(len(window))).sum() / weight.sum())


def test_markings_are_drawn_at_their_lateral_offsets():
    camera = STRAIGHT.camera
    xy, heading = pose(STRAIGHT, 0, 0, 100.0, 0.5)  # lane 0 centre is 2 m left of the road centre
    image = grey(render(STRAIGHT, xy, heading))
    col0, _ = ego_pixel(camera)
    # The ego stands 1.5 m left of the road centre: markings at -2.5 m, +1.5 m (dashed) and +5.5 m.
    expected = {rel_m: col0 + rel_m / camera.m_per_px for rel_m in (-2.5, 1.5, 5.5)}
    for rel_m in (-2.5, 5.5):  # continuous: every row away from the ego car
        for row in (5, 30, 50):
            assert marking_column(image[row], expected[rel_m]) == pytest.approx(expected[rel_m], abs=0.15)
    dashed = [row for row in range(image.shape[0]) if image[row, round(expected[1.5])] > 150]
    assert dashed, "no dash of the centre marking in view"
    assert marking_column(image[dashed[len(dashed) // 2]], expected[1.5]) == pytest.approx(expected[1.5], abs=0.15)
    # The brightest columns of a row are exactly the markings.
    brightest = np.sort(np.argsort(image[30])[-2:])
    assert np.allclose(brightest, [round(expected[-2.5]), round(expected[5.5])], atol=1)


def test_vehicles_and_the_red_ego_appear_where_they_are():
    camera = STRAIGHT.camera
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    other, other_heading = pose(STRAIGHT, 0, 1, 110.0)  # 10 m ahead in the right lane
    image = render(STRAIGHT, xy, heading, np.array([[*other, other_heading, 5.0, 2.0]]))
    behind_centre = other - np.array([1.5, 0.0])  # its body, clear of the windscreen
    col, row = np.rint(world_to_pixel(behind_centre[None], xy, heading, camera)[0]).astype(int)
    assert tuple(image[row, col]) == TRAFFIC_RGB[0]
    col0, row0 = ego_pixel(camera)
    # 1.5 m behind the ego centre: its body, clear of the dark windscreen ahead of the centre.
    assert tuple(image[round(row0 + 1.5 / camera.m_per_px), round(col0)]) == EGO_RGB
    # Nothing but the ego is red.
    red = (image[..., 0] > 180) & (image[..., 1] < 60) & (image[..., 2] < 60)
    ys, xs = np.nonzero(red)
    assert abs(xs.mean() - col0) < 1.0 and abs(ys.mean() - row0) < 2.0


def test_vehicles_out_of_view_are_culled_and_empty_traffic_works():
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    far = np.array([[xy[0] + 200.0, xy[1], 0.0, 5.0, 2.0]])
    assert np.array_equal(render(STRAIGHT, xy, heading, far), render(STRAIGHT, xy, heading))


def test_verge_and_road_differ():
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    image = render(STRAIGHT, xy, heading).astype(int)
    col0, _ = ego_pixel(STRAIGHT.camera)
    road = image[10, round(col0) + 3]  # asphalt between the ego lane's markings
    verge = image[10, 2]
    assert np.abs(road - verge).sum() > 60


def test_guardrails_only_when_the_road_has_them():
    scenario = load_scenario("s-curve-guardrails")
    xy, heading = pose(scenario, 0, 0, 20.0)
    with_rails = render(scenario, xy, heading)
    no_rails = scenario.model_copy(update={"road": scenario.road.model_copy(update={"guardrails": False})})
    bare = render(no_rails, xy, heading)
    changed = np.any(with_rails != bare, axis=2)
    # Two rails along the whole image height, made of metal-coloured pixels and dark posts.
    assert changed.sum() > 2 * with_rails.shape[0]
    assert (changed.sum(axis=1) >= 2).all()
    metal = np.all(np.abs(with_rails.astype(int) - GUARDRAIL_RGB) < 25, axis=2) & changed
    posts = np.all(with_rails == POST_RGB, axis=2)
    assert metal.sum() > with_rails.shape[0] and posts.sum() > 10
    assert not np.all(bare == POST_RGB, axis=2).any()


def test_night_is_darker_but_the_headlights_light_the_road_ahead():
    xy, heading = pose(CURVED, 0, 0, 20.0)
    day = grey(render(CURVED, xy, heading))
    night = grey(render(CURVED, xy, heading, conditions=Conditions(lighting="night")))
    dusk = grey(render(CURVED, xy, heading, conditions=Conditions(lighting="dusk")))
    assert night.mean() < 0.5 * day.mean()
    assert night.mean() < dusk.mean() < day.mean()
    col0, row0 = ego_pixel(CURVED.camera)
    ahead = night[round(row0) - 25 : round(row0) - 10, round(col0) - 3 : round(col0) + 4].mean()
    beside = night[round(row0) - 25 : round(row0) - 10, :10].mean()
    assert ahead > 3 * beside


def test_fog_lowers_contrast_more_with_distance():
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    clear = grey(render(STRAIGHT, xy, heading))
    fog = grey(render(STRAIGHT, xy, heading, conditions=Conditions(weather="fog")))
    row0 = round(ego_pixel(STRAIGHT.camera)[1])
    near, far = slice(row0 - 3, row0 + 4), slice(0, 7)  # ~0 m and ~22 m ahead

    def contrast(image, rows):
        return image[rows].std()

    near_kept = contrast(fog, near) / contrast(clear, near)
    far_kept = contrast(fog, far) / contrast(clear, far)
    assert far_kept < 0.5 * near_kept
    assert far_kept < 0.3


def test_rain_is_noisy_from_the_rng_but_markings_stay_detectable():
    conditions = Conditions(weather="rain")
    xy, heading = pose(CURVED, 0, 0, 20.0, 0.4)
    clear = render(CURVED, xy, heading)
    rain = render(CURVED, xy, heading, conditions=conditions, seed=1)
    assert np.abs(rain.astype(int) - clear).mean() > 5
    assert np.array_equal(rain, render(CURVED, xy, heading, conditions=conditions, seed=1))
    assert not np.array_equal(rain, render(CURVED, xy, heading, conditions=conditions, seed=2))
    detector = LaneDetector(CURVED.camera, CURVED.road.lane_width_m, ema_alpha=1.0)
    estimate = detector.detect(rain)
    assert estimate.found and estimate.left_px is not None and estimate.right_px is not None
    assert estimate.offset_m == pytest.approx(0.4, abs=0.15)


def test_worn_markings_leave_fewer_marking_pixels():
    worn = CURVED.model_copy(update={"conditions": Conditions(marking_wear=0.6)})
    counts = []
    for scenario in (CURVED, worn):
        geometry = build_geometry(scenario)
        renderer = CameraRenderer(geometry, scenario.camera, Conditions())  # same light: only the paint differs
        total = 0
        for s_m in (5.0, 20.0, 35.0):
            xy, heading = pose(scenario, 0, 0, s_m)
            total += int((grey(renderer.render(xy, heading, CAR_M, NO_TRAFFIC, np.random.default_rng(0))) > 170).sum())
        counts.append(total)
    assert counts[1] < 0.7 * counts[0]


def test_rendering_does_not_change_the_geometry_or_the_inputs():
    geometry = build_geometry(CURVED)
    before = geometry.marking_segments.copy()
    xy, heading = pose(CURVED, 1, 0, 10.0)
    vehicles = np.array([[*pose(CURVED, 1, 1, 20.0)[0], heading, 5.0, 2.0]])
    kept = vehicles.copy()
    render(CURVED, xy, heading, vehicles, geometry=geometry)
    assert np.array_equal(geometry.marking_segments, before) and np.array_equal(vehicles, kept)
