"""The front (windscreen) camera: the pinhole model, what is drawn where, the exact mirror, the lane detector."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from lkbench.road import build_geometry, build_network, segment_nodes
from lkbench.scenario import Camera, Conditions, load_scenario
from lkbench.sensors.camera import MOUNT_AHEAD_M, TRAFFIC_RGB, VERGE_RGB, CameraRenderer, FrontProjection, ego_pixel
from lkbench.sensors.lane_detector import FrontLaneDetector, LaneDetector, make_lane_detector, measure_accuracy

STRAIGHT = load_scenario("straight-clear")
CURVED = load_scenario("curved-traffic")
FRONT = Camera(view="front", width_px=128, height_px=96)
CAR_M = (5.0, 2.0)
NO_TRAFFIC = np.zeros((0, 5))


def pose(scenario, piece: int, lane: int, s_m: float, lateral_m: float = 0.0) -> tuple[np.ndarray, float]:
    lane_obj = build_network(scenario).get_lane(segment_nodes(piece) + (lane,))
    return lane_obj.position(s_m, lateral_m), lane_obj.heading_at(s_m)


def render(scenario, xy, heading, vehicles=NO_TRAFFIC, camera=FRONT, conditions=None, geometry=None):
    renderer = CameraRenderer(geometry or build_geometry(scenario), camera, conditions or scenario.conditions)
    return renderer.render(xy, heading, CAR_M, vehicles, np.random.default_rng(0))


def grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(float)


@pytest.mark.parametrize("size", [(96, 96), (224, 224), (160, 64)])
def test_image_shape_dtype_and_no_verge_gap_at_the_edges(size):
    camera = Camera(view="front", width_px=size[0], height_px=size[1])
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    image = render(STRAIGHT, xy, heading, camera=camera)
    assert image.shape == (size[1], size[0], 3) and image.dtype == np.uint8
    # The ego lane's asphalt fills the bottom centre: the ground patch covers all the ground seen.
    assert tuple(image[-1, size[0] // 2]) != VERGE_RGB


@pytest.mark.parametrize("pitch_deg", [3.0, 5.0, 20.0])
def test_projection_round_trip_and_the_ground_seen(pitch_deg):
    front = FrontProjection(FRONT.model_copy(update={"pitch_deg": pitch_deg}))
    ground = np.array([[0.0, front.near_m], [-2.0, 5.0], [3.0, 9.0]])
    pixels, depth = front.to_image(ground[:, 0], ground[:, 1], np.zeros(3))
    assert (depth > 0).all()
    np.testing.assert_allclose(front.to_ground(pixels), ground, atol=1e-9)
    # The bottom edge sees near_m ahead, the top edge the ground where the axis meets it.
    assert pixels[0] == pytest.approx(((FRONT.width_px - 1) / 2, FRONT.height_px - 0.5))
    top = front.to_ground(np.array([[63.5, -0.5]]))[0]
    assert top[1] == pytest.approx(FRONT.height_m / math.tan(math.radians(pitch_deg)))
    # Farther is higher in the image; to the right is right.
    assert pixels[2, 1] < pixels[1, 1] < pixels[0, 1] and pixels[1, 0] < 63.5 < pixels[2, 0]


def marking_column(row: np.ndarray, expected: float, half_window: int = 3) -> float:
    start = int(round(expected)) - half_window
    window = row[start : start + 2 * half_window + 1]
    weight = np.maximum(window - np.median(row), 0.0)
    return start + float((weight * np.arange(len(window))).sum() / weight.sum())


@pytest.mark.parametrize("lateral_m", [0.0, 0.6])
def test_continuous_markings_are_where_the_pinhole_puts_them(lateral_m):
    # Lane 0 of straight-clear: its left marking (continuous) 2 m left of the lane centre.
    xy, heading = pose(STRAIGHT, 0, 0, 100.0, lateral_m)
    image = grey(render(STRAIGHT, xy, heading))
    front = FrontProjection(FRONT)
    for row in (10, 25, 40):
        ahead_m = front.to_ground(np.array([[0.0, row]]))[0, 1]  # the ground one image row sees
        (col, _), _ = front.to_image(np.array(-2.0 - lateral_m), np.array(ahead_m), np.array(0.0))
        found = marking_column(image[row], col)
        assert found == pytest.approx(col, abs=0.3)


def test_a_car_ahead_is_an_upright_box_and_a_car_behind_is_not_seen():
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    ahead, _ = pose(STRAIGHT, 0, 0, 112.0)
    behind, _ = pose(STRAIGHT, 0, 0, 90.0)
    image = render(STRAIGHT, xy, heading, np.array([[*ahead, heading, 5.0, 2.0]]))
    front = FrontProjection(FRONT)
    # Its rear face stands 12 - 2.5 m ahead of the ego centre: it rises from the ground there to the
    # image top (the camera, 1.3 m up and pitched down, sees no higher than its axis).
    (col, bottom), _ = front.to_image(np.array(0.0), np.array(9.5 - MOUNT_AHEAD_M), np.array(0.0))
    column = np.all(image[:, round(col)] == TRAFFIC_RGB[0], axis=1)
    assert np.flatnonzero(column).max() == pytest.approx(bottom, abs=1.0)
    assert column[: round(bottom) - 1].all()
    assert np.array_equal(
        render(STRAIGHT, xy, heading, np.array([[*behind, heading, 5.0, 2.0]])), render(STRAIGHT, xy, heading)
    )


def test_conditions_darken_and_fog_grows_with_distance():
    xy, heading = pose(STRAIGHT, 0, 0, 100.0)
    day = grey(render(STRAIGHT, xy, heading))
    night = grey(render(STRAIGHT, xy, heading, conditions=Conditions(lighting="night")))
    # The camera looks along the headlight beams: dark only where they do not reach (the far corners).
    assert night.mean() < 0.75 * day.mean()
    assert night[:5, :10].mean() < 0.3 * day[:5, :10].mean()
    fog = grey(render(STRAIGHT, xy, heading, conditions=Conditions(weather="fog")))
    near, far = slice(40, 50), slice(0, 10)  # ~4 m and ~12 m ahead: both show the lane markings

    def kept(rows: slice) -> float:  # contrast along the rows (fog also grades down the image)
        return float(fog[rows].std(axis=1).mean() / day[rows].std(axis=1).mean())

    assert kept(far) < 0.7 * kept(near)


def mirrored_worlds(scenario, piece: int, s_m: float, lateral_m: float):
    """The road and a car in the ego's frame (ego at the origin, heading 0), and their mirror images.

    In the ego's frame the mirror is ``y -> -y`` (exact in floating point); the paved edges swap sides.
    """
    geometry = build_geometry(scenario)
    xy, heading = pose(scenario, piece, 0, s_m, lateral_m)
    other, other_heading = pose(scenario, piece, 1, s_m + 12.0)
    c, s = math.cos(heading), math.sin(heading)
    to_ego = np.array([[c, s], [-s, c]])

    def world(sign: float):
        def points(p: np.ndarray) -> np.ndarray:
            return ((p.reshape(-1, 2) - xy) @ to_ego.T * [1.0, sign]).reshape(p.shape)

        left, right = points(geometry.paved_left_xy), points(geometry.paved_right_xy)
        moved = dataclasses.replace(
            geometry,
            centerline_xy=points(geometry.centerline_xy),
            paved_left_xy=left if sign > 0 else right,
            paved_right_xy=right if sign > 0 else left,
            marking_segments=points(geometry.marking_segments),
            boundary_segments=points(geometry.boundary_segments),
        )
        car = np.array([[*points(other), sign * (other_heading - heading), 5.0, 2.0]])
        return moved, car

    return world(1.0), world(-1.0)


@pytest.mark.parametrize("view", ["bev", "front"])
@pytest.mark.parametrize("conditions", [Conditions(), Conditions(lighting="night", weather="fog")])
def test_the_mirrored_frame_is_the_frame_of_the_mirrored_world(view, conditions):
    camera = CURVED.camera.model_copy(update={"view": view})
    (road, car), (mirrored_road, mirrored_car) = mirrored_worlds(CURVED, 1, 20.0, 0.4)
    frames = [
        CameraRenderer(g, camera, conditions).render(np.zeros(2), 0.0, CAR_M, v, np.random.default_rng(0))
        for g, v in ((road, car), (mirrored_road, mirrored_car))
    ]
    flipped = frames[0][:, ::-1].astype(int)
    difference = np.abs(flipped - frames[1])
    # Equal up to OpenCV's anti-aliased edges, which are not mirror symmetric to the last grey levels.
    assert difference.mean() < 0.1 and (difference > 2).mean() < 0.005, (difference.mean(), difference.max())
    assert np.abs(frames[0].astype(int) - frames[1]).mean() > 5 * difference.mean() + 1  # the road is not symmetric


def front_scenario(scenario):
    return scenario.model_copy(update={"camera": scenario.camera.model_copy(update={"view": "front"})})


def test_make_lane_detector_picks_the_view():
    assert isinstance(make_lane_detector(STRAIGHT.camera, 4.0, 1.0), LaneDetector)
    assert isinstance(make_lane_detector(front_scenario(STRAIGHT).camera, 4.0, 1.0), FrontLaneDetector)


def test_a_centred_ego_sees_symmetric_lines_and_a_lateral_offset_shifts_the_estimate_by_as_much():
    scenario = front_scenario(STRAIGHT)
    detector = FrontLaneDetector(scenario.camera, scenario.road.lane_width_m, ema_alpha=1.0)
    col0, _ = ego_pixel(detector.rectified)
    # At 103 m the dash painted over 108-111 m of the centre line is in view (3.7 m to 10 m ahead).
    centred = detector.detect(render(scenario, *pose(scenario, 0, 0, 103.0), camera=scenario.camera))
    assert centred.found and centred.left_px is not None and centred.right_px is not None
    assert col0 - centred.left_px == pytest.approx(centred.right_px - col0, abs=1.0)  # pixels of 0.12 m
    assert centred.offset_m == pytest.approx(0.0, abs=0.06)
    for lateral_m in (-0.6, -0.3, 0.3, 0.6):
        estimate = detector.detect(render(scenario, *pose(scenario, 0, 0, 103.0, lateral_m), camera=scenario.camera))
        assert estimate.found and estimate.offset_m - centred.offset_m == pytest.approx(lateral_m, abs=0.08)


def test_front_accuracy_on_the_curved_road_meets_the_target():
    result = measure_accuracy(front_scenario(load_scenario("curved-clear")), samples=150, rng=np.random.default_rng(3))
    assert result["found_rate"] >= 0.95 and result["mean_abs_error_m"] <= 0.15
