"""The ego car's sensors on one road, and one step's readings of them.

:class:`SensorRig` holds the camera, the LiDAR, the lane detector and the PID feature of one ego
car on one road; :meth:`SensorRig.measure` gives a step's :class:`Measurements`. A reading is
taken when first asked for and then kept for the step, so each step renders, scans, detects and
advances the PID at most once, and only for what is read: :class:`~lkbench.env.LaneKeepingEnv`
takes every reading (its reward, termination and ``info`` need them), a wrapper over a
highway-env environment (:mod:`lkbench.wrappers`) only those its sensors read.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from lkbench.road import RoadGeometry
from lkbench.scenario import Camera, Conditions, Lidar, Pid
from lkbench.scenario import LaneDetector as LaneDetectorSettings
from lkbench.sensors.camera import CameraRenderer
from lkbench.sensors.lane_detector import LaneEstimate, make_lane_detector
from lkbench.sensors.lidar import LidarScanner
from lkbench.sensors.pid import PIDFeature
from lkbench.sensors.scene import SceneFacts

__all__ = ["Frame", "Measurements", "SensorRig", "front_bumper_xy", "traffic_boxes"]


def traffic_boxes(others: Sequence) -> np.ndarray:
    """(K, 5) rows ``[x, y, heading, length_m, width_m]`` of highway-env vehicles or objects."""
    if not others:
        return np.zeros((0, 5))
    return np.array([[v.position[0], v.position[1], v.heading, v.LENGTH, v.WIDTH] for v in others])


def front_bumper_xy(xy: np.ndarray, heading_rad: float, length_m: float) -> np.ndarray:
    """The centre of a car's front bumper, where the LiDAR sits."""
    return xy + length_m / 2 * np.array([math.cos(heading_rad), math.sin(heading_rad)])


@dataclass(frozen=True)
class Frame:
    """Where the ego car and what its sensors can see are at one step (world metres, highway-env's axes)."""

    ego_xy: np.ndarray  # (2,) centre of the ego car
    ego_heading_rad: float
    ego_size_m: tuple[float, float]  # (length, width)
    traffic: np.ndarray  # (K, 5) every other vehicle and object, see traffic_boxes
    offset_m: float  # ground-truth offset from the lane centre, right +: the PID's error with pid.source ground_truth

    @property
    def lidar_origin_xy(self) -> np.ndarray:
        return front_bumper_xy(self.ego_xy, self.ego_heading_rad, self.ego_size_m[0])


class SensorRig:
    """The camera, LiDAR, lane detector and PID feature of one ego car on one road.

    :param geometry: the road the camera draws and the LiDAR senses.
    :param camera: the camera's image size and scale; ``conditions`` the lighting and weather it sees.
    :param lidar: the LiDAR's beams and range.
    :param lane_detector: the Hough detector's smoothing; ``lane_width_m`` the lane width it assumes.
    :param pid: the PID feature's gains, limits and error source; ``dt_s`` the time between two steps.
    """

    def __init__(
        self,
        geometry: RoadGeometry,
        camera: Camera,
        conditions: Conditions,
        lidar: Lidar,
        lane_detector: LaneDetectorSettings,
        pid: Pid,
        dt_s: float,
        lane_width_m: float,
    ):
        self.geometry = geometry
        self.camera = CameraRenderer(geometry, camera, conditions)
        self.lidar = LidarScanner(lidar)
        self.lane_detector = make_lane_detector(camera, lane_width_m, lane_detector.ema_alpha)
        self.pid = PIDFeature(pid, dt_s)

    def reset(self) -> None:
        """Forget the lane detector's smoothing and the PID's integral (at every episode start)."""
        self.lane_detector.reset()
        self.pid.reset()

    def measure(
        self,
        frame: Frame,
        step: int,
        rng: np.random.Generator,
        scene: Callable[[Measurements], SceneFacts] | None = None,
    ) -> Measurements:
        """The readings of step ``step`` (policy steps since the reset), each taken on first use.

        :param rng: draws the camera's rain noise.
        :param scene: builds the scene's facts from the readings; None: ``Measurements.scene`` is None.
        """
        return Measurements(self, frame, step, rng, scene)


class Measurements:
    """What the ego car's sensors read at one step, and the scene's ground truth beside it.

    Each reading is taken when first asked for and kept for the step (the PID advances once).
    """

    def __init__(
        self,
        rig: SensorRig,
        frame: Frame,
        step: int,
        rng: np.random.Generator,
        scene: Callable[[Measurements], SceneFacts] | None,
    ):
        self._rig, self.frame, self.step, self._rng, self._scene = rig, frame, step, rng, scene

    @cached_property
    def image(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB, the camera view: heading-up bird's-eye or front (``camera.view``)."""
        f = self.frame
        return self._rig.camera.render(f.ego_xy, f.ego_heading_rad, f.ego_size_m, f.traffic, self._rng)

    @cached_property
    def lidar_m(self) -> np.ndarray:
        """(beams,) float32 ranges in metres, beam 0 on the car's left."""
        f, rig = self.frame, self._rig
        return rig.lidar.scan(f.lidar_origin_xy, f.ego_heading_rad, rig.geometry.boundary_segments, f.traffic)

    @property
    def lidar_range_m(self) -> float:
        return self._rig.lidar.range_m

    @cached_property
    def lane(self) -> LaneEstimate:
        """The Hough estimate of the offset, from the camera image."""
        return self._rig.lane_detector.detect(self.image)

    @cached_property
    def pid_u(self) -> float:
        """The PID lateral correction (an observation feature, never applied).

        Its error is the lane estimate's (the ground truth with ``pid.source: ground_truth``). Until
        the detector has seen a marking since the reset it has no error to correct: the output is 0
        and the PID does not advance, so no ground truth reaches a policy through this channel.
        """
        pid = self._rig.pid
        if pid.pid.source == "ground_truth":
            return pid.step(-self.frame.offset_m)
        if not math.isfinite(self.lane.offset_m):
            return 0.0
        return pid.step(-self.lane.offset_m)

    @property
    def pid_u_max(self) -> float:
        return self._rig.pid.pid.u_max

    @cached_property
    def scene(self) -> SceneFacts | None:
        """The scene's facts; None unless a sensor reads them (``reads_scene = True``)."""
        return None if self._scene is None else self._scene(self)

    def facts(self) -> SceneFacts:
        """The scene facts, for a sensor that declared ``reads_scene = True`` (else they were not built)."""
        if self.scene is None:
            raise RuntimeError("measured.scene is None: a sensor that reads it must set reads_scene = True")
        return self.scene

    def take_all(self) -> None:
        """Take every reading now, in a fixed order: image, LiDAR, lane estimate, PID, scene."""
        _ = (self.image, self.lidar_m, self.lane, self.pid_u, self.scene)
