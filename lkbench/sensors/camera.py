"""The ego-centred, heading-aligned bird's-eye RGB camera, drawn with numpy and OpenCV.

Image conventions: ``(height_px, width_px, 3)`` uint8 RGB. Continuous pixel coordinates are
``(col, row)`` with the *centre* of pixel ``[r, c]`` at ``(c, r)`` (OpenCV's drawing convention), so
pixel ``[r, c]`` covers ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]``. The ego centre sits at
``((W - 1) / 2, ego_row_fraction * H - 0.5)``: exactly the point ``W / 2`` across and
``ego_row_fraction * H`` down from the image's top-left corner. The ego faces up (row decreasing)
and its right is image right, so with highway-env's y-down world a right curve bends right in the
image. In the ego frame, forward is ``(cos h, sin h)`` and right is ``(-sin h, cos h)``.

The ``front`` view (``camera.view: front``) is what a pinhole camera ``height_m`` above the road,
:data:`MOUNT_AHEAD_M` ahead of the ego centre and pitched ``pitch_deg`` down sees of the road
ahead: the band of a 16:9 frame (:data:`CROP_HEIGHT_OF_WIDTH`) just below its optical axis, which
passes through the top edge of the image (the paper's crop of the lower road area), resized to
the image size. Its ground is the same
drawing, a bird's-eye patch of the road ahead (:class:`FrontProjection`), warped by the
ground-to-image homography; vehicles are upright boxes of :data:`VEHICLE_HEIGHT_M`, nearest drawn
last, and the ego is not in view. Lighting, fog and rain are the same functions of each pixel's
ground point as in the bird's-eye view.

Everything that does not change per frame (colours, the lighting, fog and rain layers, the road
edge polylines) is computed once in :class:`CameraRenderer`; a frame is a few culled OpenCV calls
plus one affine colour pass ``image * gain + bias`` that carries lighting and weather.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from lkbench.road import RoadGeometry
from lkbench.scenario import Camera, Conditions

__all__ = [
    "EGO_RGB",
    "EGO_COLOUR_NAME",
    "TRAFFIC_RGB",
    "MARKING_WIDTH_M",
    "CameraRenderer",
    "FrontProjection",
    "ego_pixel",
    "marking_thickness_px",
    "world_to_pixel",
]

EGO_RGB: tuple[int, int, int] = (220, 30, 30)
"""Colour of the ego car: red, and no other object is red (the VLM prompts name it)."""
EGO_COLOUR_NAME = "red"
"""The ego colour in words, for prompts."""
TRAFFIC_RGB: tuple[tuple[int, int, int], ...] = (
    (40, 90, 210),  # blue
    (235, 195, 40),  # yellow
    (40, 175, 185),  # teal
    (140, 70, 180),  # purple
    (185, 188, 196),  # silver
)
"""Colours of the other vehicles, assigned by row index of the ``vehicles`` array (none is red)."""
ASPHALT_RGB = (70, 72, 76)
VERGE_RGB = (78, 112, 52)  # grass: greener and brighter than asphalt, a step, never a thin bright ridge
MARKING_RGB = (235, 235, 228)
GUARDRAIL_RGB = (176, 182, 190)
POST_RGB = (92, 92, 98)
WINDSCREEN_RGB = (38, 44, 56)

MARKING_WIDTH_M = 0.15
"""Painted width of a lane marking; drawn at least 1 px wide (anti-aliased) at coarse scales."""
GUARDRAIL_WIDTH_M = 0.5
"""Width of a guardrail seen from above (beam and post heads): 2 px at the default 0.3 m/px."""
POST_SIZE_M = 0.25
POST_SPACING_SAMPLES = 2
"""A guardrail post on every second boundary sample (the samples are ~1 m apart)."""
SHIFT_BITS = 4
"""Fixed-point fractional bits for OpenCV drawing: positions are kept to 1/16 px."""
_SCALE = float(1 << SHIFT_BITS)

NIGHT_AMBIENT = 0.12
NIGHT_TINT = (0.85, 0.95, 1.25)  # moonlight: bluish
HEADLIGHT_TINT = (1.0, 0.96, 0.85)  # halogen: warm white
HEADLIGHT_HALF_ANGLE_DEG = 32.0
HEADLIGHT_RANGE_M = 30.0
HEADLIGHT_SPREAD_M = 1.5
"""Distance between the two headlamps: the beam leaves the car this wide."""
HEADLIGHT_ORIGIN_M = 2.0
"""Headlights sit this far ahead of the ego centre (half a default 5 m car length)."""
NEAR_GLOW_M = 6.0
"""Radius of the dim light pool around the car, so markings beside it stay visible at night."""
DUSK_GAIN = (0.70, 0.56, 0.42)  # dimmer and warm
RAIN_CONTRAST = 0.72
RAIN_WET_RGB = (78, 82, 90)
RAIN_GAIN = 0.85
FOG_RGB = (196, 200, 206)
FOG_MAX = 0.9
FOG_SCALE_M = 10.0
"""Fog weight ``FOG_MAX * (1 - exp(-distance / FOG_SCALE_M))``: thin at the car, thick far away."""
MOUNT_AHEAD_M = 1.0
"""Front view: the camera sits on the ego's centre line this far ahead of its centre (the windscreen)."""
VEHICLE_HEIGHT_M = 1.5
"""Front view: height of the upright vehicle boxes."""
NEAR_CLIP_M = 0.2
"""Front view: a vehicle box with a corner nearer the camera plane than this is not drawn."""
CROP_HEIGHT_OF_WIDTH = 3.0 / 16.0
"""Front view: the image is the band from the optical axis down to 3/16 of the frame's width (the lower
road area of a 16:9 frame, where both lane lines of the ego lane reach the bottom edge), resized to
the image size."""
GROUND_MAX_PX = 512
"""Front view: the ground patch is at most this many pixels either way ..."""
GROUND_MIN_M_PER_PX = 0.04
"""... and no finer than this (a marking stays ~4 px wide in it)."""
RAIN_TEXTURE_SEED = 7
"""Seed of the fixed rain texture; per-frame variety comes from the caller's rng (random offsets)."""


def ego_pixel(camera: Camera) -> tuple[float, float]:
    """Continuous ``(col, row)`` of the ego centre (pixel centres at integers, see the module doc)."""
    return (camera.width_px - 1) / 2.0, camera.ego_row_fraction * camera.height_px - 0.5


def marking_thickness_px(camera: Camera) -> int:
    """Drawn thickness of a lane marking in whole pixels (OpenCV thickness, at least 1)."""
    return max(1, round(MARKING_WIDTH_M / camera.m_per_px))


def _affine(ego_xy: np.ndarray, ego_heading: float, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(M, t)`` such that pixel ``(col, row) = (xy - ego_xy) @ M.T + t``."""
    cos_h, sin_h = math.cos(ego_heading), math.sin(ego_heading)
    inv_m = 1.0 / camera.m_per_px
    # col grows with the ego's right (-sin, cos); row shrinks with its forward (cos, sin).
    matrix = np.array([[-sin_h, cos_h], [-cos_h, -sin_h]]) * inv_m
    col0, row0 = ego_pixel(camera)
    return matrix, np.array([col0, row0]) - matrix @ np.asarray(ego_xy, dtype=float)


def world_to_pixel(points_xy: np.ndarray, ego_xy: np.ndarray, ego_heading: float, camera: Camera) -> np.ndarray:
    """World points ``(n, 2)`` in metres to continuous ``(col, row)`` pixels ``(n, 2)`` of ``camera``.

    A point ``d`` metres ahead of the ego lands ``d / m_per_px`` rows above the ego centre; a
    point to the ego's right lands to the right of the centre column.
    """
    matrix, offset = _affine(ego_xy, ego_heading, camera)
    return np.asarray(points_xy, dtype=float).reshape(-1, 2) @ matrix.T + offset


def _fixed(pixels: np.ndarray) -> np.ndarray:
    """Continuous pixels to OpenCV fixed-point int32 coordinates (``SHIFT_BITS`` fraction bits)."""
    return np.rint(pixels * _SCALE).astype(np.int32)


def _box_corners(xy: np.ndarray, heading: np.ndarray, length_m: np.ndarray, width_m: np.ndarray) -> np.ndarray:
    """Corners ``(K, 8, 2)`` of K cars: body (4) then windscreen (4).

    Each quadrilateral runs rear-left, front-left, front-right, rear-right.
    """
    forward = np.stack([np.cos(heading), np.sin(heading)], axis=1)[:, None, :]
    right = np.stack([-np.sin(heading), np.cos(heading)], axis=1)[:, None, :]
    # (along, across) as fractions of (length, width): the windscreen is a dark band ahead of centre.
    along = np.array([-0.5, 0.5, 0.5, -0.5, 0.12, 0.3, 0.3, 0.12])[None, :, None]
    across = np.array([-0.5, -0.5, 0.5, 0.5, -0.5, -0.5, 0.5, 0.5])[None, :, None]
    return xy[:, None, :] + along * length_m[:, None, None] * forward + across * width_m[:, None, None] * right


class FrontProjection:
    """The pinhole model of the ``front`` view, and the bird's-eye ground patch it is warped from.

    Ground points are ``(lateral_m, ahead_m)`` from the camera's foot: right of the ego's centre
    line and ahead of the camera along the ego heading.

    :param camera: a ``view: front`` camera (image size, ``height_m``, ``pitch_deg``, ``fov_deg``).
    """

    def __init__(self, camera: Camera):
        self.camera = camera
        width, height = camera.width_px, camera.height_px
        h, pitch = camera.height_m, math.radians(camera.pitch_deg)
        self.focal_px = (width / 2.0) / math.tan(math.radians(camera.fov_deg) / 2.0)
        # The crop is CROP_HEIGHT_OF_WIDTH of the frame's width tall, resized to height_px rows as the paper does.
        self.focal_row_px = self.focal_px * height / (width * CROP_HEIGHT_OF_WIDTH)
        f_col, f_row = self.focal_px, self.focal_row_px
        cos_p, sin_p = math.cos(pitch), math.sin(pitch)
        col0, row0 = (width - 1) / 2.0, -0.5  # the optical axis meets the image's top edge
        # Homogeneous (col, row, 1) ~ ground_to_image @ (lateral, ahead, 1) for a point on the road.
        self.ground_to_image = np.array(
            [
                [f_col, col0 * cos_p, col0 * h * sin_p],
                [0.0, row0 * cos_p - f_row * sin_p, h * (f_row * cos_p + row0 * sin_p)],
                [0.0, cos_p, h * sin_p],
            ]
        )
        self.image_to_ground = np.linalg.inv(self.ground_to_image)
        # The ground seen lies between the bottom edge's ray and the top edge's (the axis) ray.
        near_m = h / math.tan(min(pitch + math.atan(height / f_row), math.radians(89.0)))
        far_m = h / math.tan(pitch)
        half_m = (width / 2.0) / f_col * h / sin_p  # half-width seen at the far edge
        m_per_px = max(GROUND_MIN_M_PER_PX, 2.0 * half_m / GROUND_MAX_PX, (far_m - near_m) / GROUND_MAX_PX)
        self.near_m = near_m
        # The bird's-eye patch drawn per frame: its "ego" is the road point near_m ahead, at its bottom edge.
        self.ground = Camera(
            width_px=min(GROUND_MAX_PX, math.ceil(2.0 * half_m / m_per_px) + 2),
            height_px=min(GROUND_MAX_PX, math.ceil((far_m - near_m) / m_per_px) + 2),
            m_per_px=m_per_px,
            ego_row_fraction=1.0,
        )
        g = self.ground
        patch_to_ground = np.array(
            [
                [m_per_px, 0.0, -m_per_px * (g.width_px - 1) / 2.0],
                [0.0, -m_per_px, near_m + m_per_px * (g.height_px - 0.5)],
                [0, 0, 1.0],
            ]
        )
        self.patch_to_image = self.ground_to_image @ patch_to_ground

    def to_ground(self, pixels: np.ndarray) -> np.ndarray:
        """Continuous image ``(col, row)`` pixels ``(n, 2)`` to ground ``(lateral_m, ahead_m)`` ``(n, 2)``."""
        points = (
            np.asarray(pixels, dtype=float).reshape(-1, 2) @ self.image_to_ground[:, :2].T + self.image_to_ground[:, 2]
        )
        return points[:, :2] / points[:, 2:]

    def to_image(self, lateral_m: np.ndarray, ahead_m: np.ndarray, up_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image ``(col, row)`` of camera-relative points ``up_m`` above the road, and their depth (m)."""
        h, pitch = self.camera.height_m, math.radians(self.camera.pitch_deg)
        below = h - up_m
        depth = ahead_m * math.cos(pitch) + below * math.sin(pitch)
        down = below * math.cos(pitch) - ahead_m * math.sin(pitch)
        safe = np.where(depth > 0.0, depth, 1.0)
        cols = (self.camera.width_px - 1) / 2.0 + self.focal_px * lateral_m / safe
        rows = -0.5 + self.focal_row_px * down / safe
        return np.stack([cols, rows], axis=-1), depth

    def pixel_grid_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward and rightward metres from the ego centre of the ground seen by every pixel, each (H, W)."""
        cam = self.camera
        rows, cols = np.mgrid[0 : cam.height_px, 0 : cam.width_px].astype(float)
        ground = self.to_ground(np.stack([cols.ravel(), rows.ravel()], axis=1))
        shape = (cam.height_px, cam.width_px)
        return ground[:, 1].reshape(shape) + MOUNT_AHEAD_M, ground[:, 0].reshape(shape)


class CameraRenderer:
    """Draws the camera image (bird's-eye or front view) of one road under fixed conditions.

    :param geometry: the road to draw (from :func:`lkbench.road.build_geometry` or
        :func:`lkbench.network_road.derive_road`; wear already applied).
    :param camera: the view and its image size, scale or pinhole model.
    :param conditions: lighting and weather (precomputed here into per-pixel gain and bias layers).
    """

    def __init__(self, geometry: RoadGeometry, camera: Camera, conditions: Conditions):
        self.geometry = geometry
        self.camera = camera
        self.conditions = conditions
        self.front = FrontProjection(camera) if camera.view == "front" else None
        # What is drawn with OpenCV: the image itself, or the front view's bird's-eye ground patch.
        drawn = camera if self.front is None else self.front.ground
        self._drawn = drawn
        height, width = drawn.height_px, drawn.width_px
        m = drawn.m_per_px
        col0, row0 = ego_pixel(drawn)
        # Farthest image corner from the ego, in metres: anything farther cannot be seen.
        reach_m = m * math.hypot(max(col0, width - 1 - col0) + 0.5, max(row0, height - 1 - row0) + 0.5)
        self._reach_m = reach_m

        centre = geometry.centerline_xy
        self._left_edge, self._right_edge = geometry.paved_left_xy, geometry.paved_right_xy
        self._strip = geometry.strip
        self._strips = int(geometry.strip.max()) + 1 if len(geometry.strip) else 0
        self._centre_x, self._centre_y = centre[:, 0].copy(), centre[:, 1].copy()
        self._centre_r2 = (reach_m + geometry.road_half_width_m + 2.0) ** 2

        marks = geometry.marking_segments
        self._mark_ends = marks.reshape(-1, 2, 2)
        self._mark_mid = 0.5 * (marks[:, :2] + marks[:, 2:])
        self._mark_r2 = (reach_m + 2.0) ** 2
        self._mark_px = marking_thickness_px(drawn)

        rails = geometry.boundary_segments if geometry.guardrails else np.zeros((0, 4))
        self._rail_ends = rails.reshape(-1, 2, 2)
        self._rail_mid = 0.5 * (rails[:, :2] + rails[:, 2:])
        self._rail_r2 = (reach_m + 1.5) ** 2
        self._rail_px = max(1, round(GUARDRAIL_WIDTH_M / m))
        self._posts = rails[::POST_SPACING_SAMPLES, :2].copy()
        self._post_px = max(1, round(POST_SIZE_M / m))

        self._background = np.empty((height, width, 3), np.uint8)
        self._background[:] = VERGE_RGB
        self._gain, self._bias = self._condition_layers()
        self._rain = self._rain_texture() if conditions.weather == "rain" else None

    # ----- precomputed condition layers -------------------------------------------------------

    def _pixel_grid_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward and rightward metres from the ego centre of every pixel centre (its ground point), each (H, W)."""
        if self.front is not None:
            return self.front.pixel_grid_m()
        cam = self.camera
        col0, row0 = ego_pixel(cam)
        rows, cols = np.mgrid[0 : cam.height_px, 0 : cam.width_px].astype(float)
        return (row0 - rows) * cam.m_per_px, (cols - col0) * cam.m_per_px

    def _lighting(self) -> np.ndarray:
        """Per-pixel RGB light gain (H, W, 3): 1 by day, warm and dim at dusk, headlights at night."""
        cam = self.camera
        shape = (cam.height_px, cam.width_px, 3)
        lighting = self.conditions.lighting
        if lighting == "day":
            return np.ones(shape)
        if lighting == "dusk":
            return np.broadcast_to(np.array(DUSK_GAIN), shape).copy()
        forward, lateral = self._pixel_grid_m()
        ahead = forward - HEADLIGHT_ORIGIN_M
        # Angle seen from the nearer lamp: a beam from a point would draw a thin bright wedge tip.
        beside = np.maximum(np.abs(lateral) - HEADLIGHT_SPREAD_M / 2.0, 0.0)
        angle = np.degrees(np.arctan2(beside, np.maximum(ahead, 1e-6)))
        # Soft-edged cone that fades with distance, plus a dim pool of light around the car.
        cone = np.clip((HEADLIGHT_HALF_ANGLE_DEG - angle) / 8.0, 0.0, 1.0) * (ahead > 0)
        cone *= np.exp(-((np.maximum(ahead, 0.0) / HEADLIGHT_RANGE_M) ** 2))
        glow = 0.55 * np.exp(-((forward**2 + lateral**2) / NEAR_GLOW_M**2))
        beam = np.maximum(cone, glow)[..., None]
        return NIGHT_AMBIENT * np.array(NIGHT_TINT) * (1.0 - beam) + beam * np.array(HEADLIGHT_TINT)

    def _condition_layers(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """uint8 ``gain`` (x/255) and ``bias`` layers with ``out = image * gain + bias``; None for day/clear."""
        cond = self.conditions
        if cond.lighting == "day" and cond.weather == "clear":
            return None, None
        light = self._lighting()
        gain = light.copy()
        bias = np.zeros_like(light)
        if cond.weather == "rain":
            # Darker, washed-out wet scene: blend towards a wet grey.
            gain *= RAIN_GAIN * RAIN_CONTRAST
            bias += light * RAIN_GAIN * (1.0 - RAIN_CONTRAST) * np.array(RAIN_WET_RGB)
        elif cond.weather == "fog":
            forward, lateral = self._pixel_grid_m()
            fog = (FOG_MAX * (1.0 - np.exp(-np.hypot(forward, lateral) / FOG_SCALE_M)))[..., None]
            gain *= 1.0 - fog
            # The fog itself is lit by the same light (dark at night except in the headlight beams).
            bias += light * fog * np.array(FOG_RGB)
        gain_u8 = np.clip(np.rint(gain * 255.0), 0, 255).astype(np.uint8)
        bias_u8 = np.clip(np.rint(bias), 0, 255).astype(np.uint8)
        return gain_u8, bias_u8

    def _rain_texture(self) -> np.ndarray:
        """A fixed (2H, 2W, 3) layer of raindrop speckles and slanted streaks, added before lighting."""
        cam = self.camera
        height, width = 2 * cam.height_px, 2 * cam.width_px
        rng = np.random.default_rng(RAIN_TEXTURE_SEED)
        texture = np.zeros((height, width), np.uint8)
        drops = rng.random((height, width)) < 0.012
        texture[drops] = rng.integers(25, 60, int(drops.sum()), dtype=np.uint8)
        streaks = max(1, int(0.004 * height * width))
        start = rng.uniform((0, 0), (width, height), (streaks, 2))
        length_px = rng.uniform(3.0, 7.0, streaks)
        # Slanted well away from the road direction so they never pass for lane markings.
        angle = np.radians(rng.uniform(55.0, 70.0, streaks))
        end = start + length_px[:, None] * np.stack([np.sin(angle), -np.cos(angle)], axis=1)
        lines = _fixed(np.stack([start, end], axis=1))
        cv2.polylines(texture, list(lines), False, 45, 1, cv2.LINE_AA, SHIFT_BITS)
        return np.repeat(texture[..., None], 3, axis=2)

    # ----- per frame ---------------------------------------------------------------------------

    def render(
        self,
        ego_xy: np.ndarray,
        ego_heading: float,
        ego_size_m: tuple[float, float],
        vehicles: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """One camera frame ``(height_px, width_px, 3)`` uint8 RGB of the ego's view.

        :param ego_xy: ego centre, world metres (2,).
        :param ego_heading: ego heading, radians (highway-env convention).
        :param ego_size_m: ego ``(length, width)`` in metres.
        :param vehicles: other vehicles ``(K, 5)``: ``x, y, heading, length_m, width_m``; row ``i``
            gets ``TRAFFIC_RGB[i % 5]``, so a fixed order keeps each car's colour.
        :param rng: draws the rain noise offsets (used only in rain).

        Positions are drawn to 1/16 px (anti-aliased), so sub-pixel motion shows in the image.
        """
        ego_xy = np.asarray(ego_xy, dtype=float)
        vehicles = np.asarray(vehicles, dtype=float).reshape(-1, 5)
        if self.front is None:
            image, matrix, offset = self._draw_ground(ego_xy, ego_heading)
            self._draw_top_boxes(image, ego_xy, ego_heading, ego_size_m, vehicles, matrix, offset)
        else:
            ahead = (MOUNT_AHEAD_M + self.front.near_m) * np.array([math.cos(ego_heading), math.sin(ego_heading)])
            ground, _, _ = self._draw_ground(ego_xy + ahead, ego_heading)
            cam = self.camera
            # The patch holds all the ground seen; replicate its edge for the half pixel a bilinear tap reaches beyond.
            size = (cam.width_px, cam.height_px)
            image = cv2.warpPerspective(ground, self.front.patch_to_image, size, borderMode=cv2.BORDER_REPLICATE)
            self._draw_upright_boxes(image, ego_xy, ego_heading, vehicles)

        if self._rain is not None:
            dy, dx = rng.integers(0, (self.camera.height_px + 1, self.camera.width_px + 1))
            cv2.add(image, self._rain[dy : dy + self.camera.height_px, dx : dx + self.camera.width_px], dst=image)
        if self._gain is not None and self._bias is not None:
            cv2.multiply(image, self._gain, dst=image, scale=1.0 / 255.0)
            cv2.add(image, self._bias, dst=image)
        return image

    def _draw_ground(self, ego_xy: np.ndarray, heading: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The road, guardrails and markings of the bird's-eye drawing with its ego point at ``ego_xy``.

        :returns: the new drawing and its world-to-pixel affine ``(M, t)``.
        """
        matrix, offset = _affine(ego_xy, heading, self._drawn)
        image = self._background.copy()
        ex, ey = ego_xy

        # Paved surface: one polygon (left edge, then right edge backwards) per visible run of a strip.
        near = np.flatnonzero((self._centre_x - ex) ** 2 + (self._centre_y - ey) ** 2 < self._centre_r2)
        if near.size > 1:
            cuts = np.diff(near) != 1
            if self._strips > 1:
                cuts |= np.diff(self._strip[near]) != 0
            runs = [run for run in np.split(near, np.flatnonzero(cuts) + 1) if run.size > 1]
            # One fillPoly call per strip: one call fills where its polygons overlap even-odd (a hole),
            # and strips do overlap (side-by-side lanes of a highway-env road, pieces that meet).
            for strip in sorted({int(self._strip[run[0]]) for run in runs}):
                polygons = [
                    _fixed(np.concatenate([self._left_edge[run], self._right_edge[run[::-1]]]) @ matrix.T + offset)
                    for run in runs
                    if self._strip[run[0]] == strip
                ]
                cv2.fillPoly(image, polygons, ASPHALT_RGB, cv2.LINE_AA, SHIFT_BITS)

        if len(self._rail_mid):
            self._draw_guardrails(image, ego_xy, matrix, offset)

        near = np.flatnonzero(((self._mark_mid - ego_xy) ** 2).sum(axis=1) < self._mark_r2)
        if near.size:
            ends = self._mark_ends[near].reshape(-1, 2)
            lines = _fixed(ends @ matrix.T + offset).reshape(-1, 2, 2)
            # An (N, 2, 2) array is N polylines to OpenCV; its stubs want a sequence of arrays.
            cv2.polylines(image, lines, False, MARKING_RGB, self._mark_px, cv2.LINE_AA, SHIFT_BITS)  # type: ignore[call-overload]
        return image, matrix, offset

    def _draw_top_boxes(
        self,
        image: np.ndarray,
        ego_xy: np.ndarray,
        ego_heading: float,
        ego_size_m: tuple[float, float],
        vehicles: np.ndarray,
        matrix: np.ndarray,
        offset: np.ndarray,
    ) -> None:
        """The bird's-eye view's cars seen from above, the ego last."""
        ex, ey = ego_xy
        seen = ((vehicles[:, :2] - ego_xy) ** 2).sum(axis=1) < (self._reach_m + vehicles[:, 3]) ** 2
        boxes = np.concatenate([vehicles[seen], np.array([[ex, ey, ego_heading, ego_size_m[0], ego_size_m[1]]])])
        colours = [TRAFFIC_RGB[i % len(TRAFFIC_RGB)] for i in np.flatnonzero(seen)] + [EGO_RGB]
        corners = _box_corners(boxes[:, :2], boxes[:, 2], boxes[:, 3], boxes[:, 4])
        corners_px = _fixed(corners.reshape(-1, 2) @ matrix.T + offset).reshape(-1, 2, 4, 2)
        for (body, screen), colour in zip(corners_px, colours):
            cv2.fillConvexPoly(image, body, colour, cv2.LINE_AA, SHIFT_BITS)
            cv2.fillConvexPoly(image, screen, WINDSCREEN_RGB, cv2.LINE_AA, SHIFT_BITS)

    def _draw_upright_boxes(
        self, image: np.ndarray, ego_xy: np.ndarray, ego_heading: float, vehicles: np.ndarray
    ) -> None:
        """The front view's other cars: upright boxes, the farthest first so that nearer ones hide them."""
        assert self.front is not None
        if not len(vehicles):
            return
        forward = np.array([math.cos(ego_heading), math.sin(ego_heading)])
        right = np.array([-forward[1], forward[0]])
        camera_xy = ego_xy + MOUNT_AHEAD_M * forward
        footprint = _box_corners(vehicles[:, :2], vehicles[:, 2], vehicles[:, 3], vehicles[:, 4])[:, :4] - camera_xy
        lateral = np.tile(footprint @ right, 2)
        ahead = np.tile(footprint @ forward, 2)
        up = np.repeat(np.array([0.0, VEHICLE_HEIGHT_M]), 4)[None, :]
        pixels, depth = self.front.to_image(lateral, ahead, up)
        in_front = np.flatnonzero(depth.min(axis=1) > NEAR_CLIP_M)
        for i in in_front[np.argsort(-depth[in_front].mean(axis=1))]:
            hull = cv2.convexHull(_fixed(pixels[i]))
            cv2.fillConvexPoly(image, hull, TRAFFIC_RGB[i % len(TRAFFIC_RGB)], cv2.LINE_AA, SHIFT_BITS)

    def _draw_guardrails(self, image: np.ndarray, ego_xy: np.ndarray, matrix: np.ndarray, offset: np.ndarray) -> None:
        """Metallic rails along the kerbs with dark posts every ~2 m."""
        near = np.flatnonzero(((self._rail_mid - ego_xy) ** 2).sum(axis=1) < self._rail_r2)
        if not near.size:
            return
        ends = self._rail_ends[near].reshape(-1, 2)
        lines = _fixed(ends @ matrix.T + offset).reshape(-1, 2, 2)
        cv2.polylines(image, lines, False, GUARDRAIL_RGB, self._rail_px, cv2.LINE_AA, SHIFT_BITS)  # type: ignore[call-overload]
        posts = np.rint(self._posts[near[near % POST_SPACING_SAMPLES == 0] // POST_SPACING_SAMPLES] @ matrix.T + offset)
        posts = posts.astype(np.intp) - self._post_px // 2
        height, width = image.shape[:2]
        for dc in range(self._post_px):
            for dr in range(self._post_px):
                cols, rows = posts[:, 0] + dc, posts[:, 1] + dr
                inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
                image[rows[inside], cols[inside]] = POST_RGB
