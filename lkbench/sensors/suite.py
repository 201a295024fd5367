"""Compose the sensors into the environment's observation.

Every step the sensors' readings are taken once (:class:`~lkbench.sensors.rig.Measurements`:
camera image, LiDAR ranges, lane estimate, PID correction, each on first use). A :class:`Sensor`
then turns the ego state and the measurements into one entry of the observation ``Dict``. The
built-in sensors are ``image``, ``lidar`` and ``pid``; to add one of your own, pass any object
with the :class:`Sensor` methods in ``LaneKeepingEnv(..., sensors=[...])`` (or
``lkbench.wrappers.SensorObservation(env, sensors=[...])`` on a highway-env environment); to drop
one, leave it out of that list. The semantic channel's sensors (:mod:`lkbench.semantic`) also read
the scene's ground truth (:class:`~lkbench.sensors.scene.SceneFacts`): a sensor that does says so
with ``reads_scene = True``, and without one the facts are not built.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np
from gymnasium import spaces
from highway_env import utils
from highway_env.road.lane import AbstractLane

from lkbench.network_road import lane_curvature_1pm
from lkbench.scenario import Scenario, SensorSettings
from lkbench.sensors.lidar import normalise
from lkbench.sensors.rig import Measurements

__all__ = [
    "EgoState",
    "Measurements",
    "ego_state",
    "Sensor",
    "ImageSensor",
    "LidarSensor",
    "PidSensor",
    "default_sensors",
    "observation_space",
    "observe",
    "reads_scene",
    "reset_sensors",
    "sensor_info",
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
    lane_s_m: float  # arc length of the ego along that lane


def ego_state(vehicle, lane: AbstractLane) -> EgoState:
    """The ground truth of a highway-env ``vehicle`` relative to ``lane`` (its assigned or its closest lane)."""
    s, offset = lane.local_coordinates(vehicle.position)
    return EgoState(
        xy=vehicle.position.copy(),
        heading_rad=float(vehicle.heading),
        speed_kmh=float(vehicle.speed * 3.6),
        offset_m=float(offset),
        heading_error_rad=float(utils.wrap_to_pi(vehicle.heading - lane.heading_at(s))),
        lane_width_m=float(lane.width_at(s)),
        curvature_1pm=lane_curvature_1pm(lane, s),
        lane_s_m=float(s),
    )


@runtime_checkable
class Sensor(Protocol):
    """One entry of the observation: a key, its space, and how to read it from a step.

    ``key`` None makes a sensor that adds no observation entry and reports only through ``info()``
    (the safety scorer). Two optional hooks are called when present: ``reset()`` at every reset,
    before the first observation of the episode, and ``info() -> dict`` after every observation,
    whose entries are merged into the step's ``info``. A sensor that reads ``measured.scene`` sets
    the class attribute ``reads_scene = True`` (see :func:`reads_scene`).
    """

    @property
    def key(self) -> str | None:
        """The observation key (None: the sensor adds no entry)."""

    def space(self) -> spaces.Space | None:
        """The gymnasium space every value returned by :meth:`observe` lies in (None when ``key`` is None)."""

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray | None:
        """The observation value for this step (None when ``key`` is None)."""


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
    """The PID correction divided by its clip, float32 in [-1, 1]; with a target speed (``pid.speed_target_kmh``)
    then the speed offset, ``(speed - target) / target`` clipped to [-1, 1].

    :param speed_target_kmh: the target the speed offset is taken from (None: the correction alone, ``(1,)``).
    """

    key = "pid"

    def __init__(self, speed_target_kmh: float | None = None):
        self.speed_target_kmh = speed_target_kmh

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1 if self.speed_target_kmh is None else 2,), dtype=np.float32)

    def observe(self, ego: EgoState, measured: Measurements) -> np.ndarray:
        values = [measured.pid_u / measured.pid_u_max]
        if self.speed_target_kmh is not None:
            values.append((ego.speed_kmh - self.speed_target_kmh) / self.speed_target_kmh)
        return np.clip(np.array(values, dtype=np.float32), -1.0, 1.0)


def default_sensors(scenario: Scenario | SensorSettings) -> list[Sensor]:
    """The paper's observation without the semantic channel: image, LiDAR and PID."""
    return [
        ImageSensor(scenario.camera.height_px, scenario.camera.width_px),
        LidarSensor(scenario.lidar.beams),
        PidSensor(scenario.pid.speed_target_kmh),
    ]


def observation_space(sensors: Sequence[Sensor]) -> spaces.Dict:
    """The ``Dict`` space of a sensor list; keys must be unique (sensors without a key add none)."""
    keys = [sensor.key for sensor in sensors if sensor.key is not None]
    duplicated = sorted({k for k in keys if keys.count(k) > 1})
    if duplicated:
        raise ValueError(f"sensors: duplicate observation keys {duplicated} (allowed: one sensor per key)")
    entries = {}
    for sensor in sensors:
        if sensor.key is not None:
            space = sensor.space()
            if space is None:
                raise ValueError(
                    f"sensors: {type(sensor).__name__} has key {sensor.key!r} but no space (allowed: a "
                    "gymnasium space for every keyed sensor)"
                )
            entries[sensor.key] = space
    return spaces.Dict(entries)


def reads_scene(sensors: Sequence[Sensor]) -> bool:
    """Whether a sensor reads :class:`SceneFacts`: the environment builds them each step only then."""
    return any(getattr(sensor, "reads_scene", False) for sensor in sensors)


def observe(sensors: Sequence[Sensor], ego: EgoState, measured: Measurements) -> dict[str, np.ndarray]:
    """The observation dict of one step; every sensor observes, those without a key for ``info`` only."""
    values = [(sensor.key, sensor.observe(ego, measured)) for sensor in sensors]
    # A keyed sensor returns an array (the protocol says so); a None would fail the observation space check loudly.
    return {key: cast(np.ndarray, value) for key, value in values if key is not None}


def reset_sensors(sensors: Sequence[Sensor]) -> None:
    """Call the optional ``reset()`` hook of every sensor (at each episode start)."""
    for sensor in sensors:
        hook = getattr(sensor, "reset", None)
        if hook is not None:
            hook()


def sensor_info(sensors: Sequence[Sensor]) -> dict[str, Any]:
    """The entries the sensors' optional ``info()`` hooks add to the step's ``info``."""
    merged: dict[str, Any] = {}
    for sensor in sensors:
        hook = getattr(sensor, "info", None)
        if hook is not None:
            merged.update(hook())
    return merged
