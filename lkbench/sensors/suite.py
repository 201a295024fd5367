"""Compose the sensors into the environment's observation.

Every step the environment measures once (:class:`Measurements`: camera image, LiDAR ranges, lane
estimate, PID correction), because the reward, the termination rules and ``info`` need those
readings whatever the policy observes. A :class:`Sensor` then turns the ego state and the
measurements into one entry of the observation ``Dict``. The built-in sensors are ``image``,
``lidar`` and ``pid``; to add one of your own, pass any object with the :class:`Sensor` methods in
``LaneKeepingEnv(..., sensors=[...])``; to drop one, leave it out of that list.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np
from gymnasium import spaces

from lkbench.scenario import Scenario
from lkbench.sensors.lane_detector import LaneEstimate
from lkbench.sensors.lidar import normalise

__all__ = [
    "EgoState",
    "Measurements",
    "Sensor",
    "ImageSensor",
    "LidarSensor",
    "PidSensor",
    "default_sensors",
    "observation_space",
    "observe",
]


@dataclass(frozen=True)
class EgoState:
    """Ground truth about the ego car after a step (what the simulator knows, not what it senses)."""

    xy: np.ndarray  # (2,) world metres
    heading_rad: float
    speed_kmh: float
    offset_m: float  # signed distance to the assigned lane's centre, right +
    heading_error_rad: float  # heading minus the lane's heading, right +
    lane_width_m: float
    curvature_1pm: float  # of the assigned lane at the ego, right turns +


@dataclass(frozen=True)
class Measurements:
    """What the ego car's sensors read this step."""

    image: np.ndarray  # (H, W, 3) uint8 RGB, heading-up bird's-eye view
    lidar_m: np.ndarray  # (beams,) float32 ranges in metres, beam 0 on the car's left
    lidar_range_m: float
    lane: LaneEstimate  # Hough estimate of the offset from the camera image
    pid_u: float  # PID lateral correction (an observation feature, never applied)
    pid_u_max: float


@runtime_checkable
class Sensor(Protocol):
    """One entry of the observation: a key, its space, and how to read it from a step."""

    key: str

    def space(self) -> spaces.Space:
        """The gymnasium space every value returned by :meth:`observe` lies in."""

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray:
        """The observation value for this step."""


class ImageSensor:
    """The camera image, channel-first uint8 (stable-baselines3 scales it to [0, 1])."""

    key = "image"

    def __init__(self, height_px: int, width_px: int):
        self._shape = (3, height_px, width_px)

    def space(self) -> spaces.Box:
        return spaces.Box(0, 255, self._shape, dtype=np.uint8)

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray:
        return np.ascontiguousarray(measured.image.transpose(2, 0, 1))


class LidarSensor:
    """LiDAR ranges divided by the maximum range, float32 in [0, 1]."""

    key = "lidar"

    def __init__(self, beams: int):
        self._beams = beams

    def space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, (self._beams,), dtype=np.float32)

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray:
        return normalise(measured.lidar_m, measured.lidar_range_m)


class PidSensor:
    """The PID correction divided by its clip, float32 in [-1, 1]."""

    key = "pid"

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray:
        value = np.clip(measured.pid_u / measured.pid_u_max, -1.0, 1.0)
        return np.array([value], dtype=np.float32)


def default_sensors(scenario: Scenario) -> list[Sensor]:
    """The paper's observation without the semantic channel: image, LiDAR and PID."""
    return [
        ImageSensor(scenario.camera.height_px, scenario.camera.width_px),
        LidarSensor(scenario.lidar.beams),
        PidSensor(),
    ]


def observation_space(sensors: Sequence[Sensor]) -> spaces.Dict:
    """The ``Dict`` space of a sensor list; keys must be unique."""
    keys = [sensor.key for sensor in sensors]
    duplicated = sorted({k for k in keys if keys.count(k) > 1})
    if duplicated:
        raise ValueError(f"sensors: duplicate observation keys {duplicated} (allowed: one sensor per key)")
    return spaces.Dict({sensor.key: sensor.space() for sensor in sensors})


def observe(sensors: Sequence[Sensor], ego: EgoState, measured: Measurements) -> dict[str, np.ndarray]:
    """The observation dict of one step."""
    return {sensor.key: sensor.observe(ego, measured) for sensor in sensors}
