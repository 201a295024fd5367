"""lkbench's sensors as gymnasium observation wrappers over any highway-env environment.

``SensorObservation(env, sensors)`` turns a highway-env environment's observation into a ``Dict``
of lkbench's sensor entries; :class:`CameraObservation` (``image``), :class:`LidarObservation`
(``lidar``), :class:`PidObservation` (``pid``) and :class:`CaptionObservation` (``semantic``,
``semantic_mirror``) are it with one sensor each. They chain in any order, each adding its
entries to the ``Dict`` of the one it wraps, and ``keep_original=True`` keeps the environment's
own observation under ``"original"``::

    env = LidarObservation(CameraObservation(gym.make("racetrack-v0"), keep_original=True))
    obs, info = env.reset(seed=0)    # obs: {"original": (2, 12, 12), "image": uint8 (3, 96, 96), "lidar": (180,)}

The sensors are the ones :class:`~lkbench.env.LaneKeepingEnv` observes with (one
:class:`~lkbench.sensors.rig.SensorRig`, the same :class:`~lkbench.sensors.suite.Sensor` list),
reading the wrapped environment every step: the ego is ``env.unwrapped.vehicle``, the traffic
every other vehicle and object of ``env.unwrapped.road``, and what highway-env does not give (the
road the camera draws, the kerbs the LiDAR sees, the lanes' order and the curvature ahead for the
captions) is derived from ``road.network`` by :func:`~lkbench.network_road.derive_road`, again
whenever the environment builds a different road. The PID's lane-centre offset and the captions'
lane are the ego's closest lane (``vehicle.lane``). A wrapper measures only what its sensors read:
give several sensors to one ``SensorObservation`` to share a camera frame between them.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from lkbench.errors import InputError
from lkbench.network_road import NetworkRoad, RoadUnavailable, derive_road
from lkbench.scenario import Scenario, SensorSettings
from lkbench.semantic import semantic_sensors
from lkbench.semantic.template import MAX_CAPTIONED_LANES
from lkbench.sensors.rig import Frame, Measurements, SensorRig, traffic_boxes
from lkbench.sensors.scene import SceneFacts, traffic_facts
from lkbench.sensors.suite import (
    EgoState,
    ImageSensor,
    LidarSensor,
    PidSensor,
    Sensor,
    default_sensors,
    ego_state,
    observation_space,
    observe,
    reads_scene,
    reset_sensors,
    sensor_info,
)

__all__ = [
    "ORIGINAL_KEY",
    "SensorObservation",
    "CameraObservation",
    "LidarObservation",
    "PidObservation",
    "CaptionObservation",
    "RoadUnavailable",
    "check_highway_env",
]

ORIGINAL_KEY = "original"
"""Key of the wrapped environment's own observation with ``keep_original=True``."""


def check_highway_env(env_id: str, flag: str) -> None:
    """Refuse (:class:`~lkbench.errors.InputError`, naming ``flag``) an id that gymnasium cannot make, or
    whose environment is not highway-env's."""
    allowed = "allowed: a highway-env id, e.g. racetrack-v0 or highway-fast-v0, or module:id of your own"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium's notes on the id: the measurement shows them
            env = gym.make(env_id)
    except (gym.error.Error, ImportError) as exc:
        raise InputError(f"{flag}: {env_id!r} cannot be made: {exc} ({allowed})") from None
    kind = type(env.unwrapped).__name__
    env.close()
    if not isinstance(env.unwrapped, AbstractEnv):
        raise InputError(f"{flag}: {env_id} is {kind}, not a highway-env environment ({allowed})")


def _settings(settings: SensorSettings | Scenario | None) -> SensorSettings:
    if settings is None:
        return SensorSettings()
    return SensorSettings.from_scenario(settings) if isinstance(settings, Scenario) else settings


def _network_signature(network) -> str | None:
    """What the road is, to tell a rebuilt copy of it from a new road; None when a lane cannot say."""
    try:
        return repr(network.to_config())
    except (NotImplementedError, AttributeError, TypeError):
        return None


class SensorObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """lkbench's sensors over a highway-env environment: its observation becomes a ``Dict`` of their entries.

    :param env: a highway-env environment (``env.unwrapped`` an ``AbstractEnv``: ``highway-v0``,
        ``racetrack-v0``, your own), or a ``SensorObservation`` over one, whose entries are kept.
    :param sensors: the sensors, default image, LiDAR and PID
        (:func:`~lkbench.sensors.suite.default_sensors`); any :class:`~lkbench.sensors.suite.Sensor`.
    :param settings: the camera, lighting and weather, LiDAR, lane detector, PID and semantic
        channel, as :class:`~lkbench.scenario.SensorSettings` or a scenario's; default lkbench's.
    :param keep_original: also keep the wrapped environment's observation, under ``original_key``.
    :raises TypeError: when ``env`` is not a highway-env environment.
    :raises ValueError: when two entries would share a key, or ``keep_original`` is asked over a
        ``SensorObservation`` (ask the innermost one).

    Every step adds the sensors' ``info()`` entries (e.g. ``caption``) to ``info``; ``measurements``,
    ``ego_state`` and ``road`` (a :class:`~lkbench.network_road.NetworkRoad`) hold the last step's.
    The camera's rain noise is drawn from a generator seeded by ``reset(seed=...)``. A copy made
    from ``env.spec`` builds its own default sensors but shares the sensor objects passed in
    ``sensors`` (they hold an episode's state): give each environment its own.
    """

    def __init__(
        self,
        env: gym.Env,
        sensors: Sequence[Sensor] | None = None,
        settings: SensorSettings | Scenario | None = None,
        keep_original: bool = False,
        original_key: str = ORIGINAL_KEY,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self,
            sensors=sensors,
            settings=settings,
            keep_original=keep_original,
            original_key=original_key,
            _disable_deepcopy=True,  # sensors may hold models; the settings are frozen
        )
        gym.ObservationWrapper.__init__(self, env)
        base = env.unwrapped
        name = type(self).__name__
        if not isinstance(base, AbstractEnv):
            raise TypeError(
                f"{name}: {type(base).__name__} is not a highway-env environment (allowed: one whose "
                "env.unwrapped is a highway_env AbstractEnv, e.g. gym.make('racetrack-v0'))"
            )
        self._base: AbstractEnv = base
        policy_hz = base.config.get("policy_frequency")
        if not isinstance(policy_hz, int | float) or policy_hz <= 0:
            raise ValueError(f"{name}: config['policy_frequency'] is {policy_hz!r} (allowed: > 0, the PID's rate)")
        self.settings = _settings(settings)
        self.sensors = list(sensors) if sensors is not None else default_sensors(self.settings)
        self._reads_scene = reads_scene(self.sensors)
        self._dt_s = 1.0 / policy_hz
        self._merges = isinstance(env, SensorObservation)
        if self._merges and keep_original:
            raise ValueError(
                f"{name}: keep_original over a SensorObservation, whose own entries are kept anyway (allowed: "
                "keep_original=True on the innermost wrapper)"
            )
        self._original_key = original_key if keep_original else None
        own = observation_space(self.sensors)
        if self._merges:
            assert isinstance(env.observation_space, spaces.Dict)  # a SensorObservation's always is
            kept = dict(env.observation_space.spaces)
        else:
            kept = {original_key: env.observation_space} if keep_original else {}
        clash = sorted(set(kept) & set(own.spaces))
        if clash:
            raise ValueError(
                f"{name}: observation keys {clash} are in the wrapped observation already (allowed: each key once)"
            )
        self.observation_space = spaces.Dict({**kept, **own.spaces})
        self._rng = np.random.default_rng()
        self._steps = 0
        self._network: object = None
        self._signature: str | None = None
        self.road: NetworkRoad | None = None
        self._rig: SensorRig | None = None
        self.measurements: Measurements | None = None
        self.ego_state: EgoState | None = None
        if self._base.road is not None:  # highway-env resets on construction: a road that lacks a piece fails here
            self._current_rig()

    # --- the road and the rig ---------------------------------------------------------------
    def _current_rig(self) -> tuple[SensorRig, NetworkRoad]:
        """The rig on the environment's road, derived again when the environment built a different one."""
        road = self._base.road
        if road is None:
            raise RoadUnavailable(f"{type(self).__name__}: env.unwrapped.road is None (reset the environment first)")
        network = road.network
        if network is not self._network:
            signature = _network_signature(network)
            if self._rig is None or self.road is None or signature is None or signature != self._signature:
                s = self.settings
                self.road = derive_road(network, s.conditions.marking_wear)
                self._rig = SensorRig(
                    self.road.geometry,
                    s.camera,
                    s.conditions,
                    s.lidar,
                    s.lane_detector,
                    s.pid,
                    self._dt_s,
                    self.road.geometry.lane_width_m,
                )
            else:  # the same road built again (highway-env builds it at every reset): keep what was derived
                self.road = replace(self.road, network=network)
            self._network, self._signature = network, signature
        assert self._rig is not None and self.road is not None
        return self._rig, self.road

    # --- gymnasium ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._steps = 0
        rig, _ = self._current_rig()
        rig.reset()
        reset_sensors(self.sensors)
        return self.observation(obs), {**info, **sensor_info(self.sensors)}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        return self.observation(obs), reward, terminated, truncated, {**info, **sensor_info(self.sensors)}

    def observation(self, observation: Any) -> dict[str, Any]:
        """The sensors' entries of this step, beside the wrapped observation's where it is kept."""
        base = self._base
        rig, road = self._current_rig()
        ego = base.vehicle
        if ego is None:
            raise RoadUnavailable(
                f"{type(self).__name__}: env.unwrapped.vehicle is None (lkbench's sensors ride on the first "
                "controlled vehicle)"
            )
        if ego.lane is None:
            raise RoadUnavailable(
                f"{type(self).__name__}: the ego vehicle is on no lane (vehicle.lane is None; the PID's "
                "lane-centre offset and the captions' lane are its lane's)"
            )
        state = ego_state(ego, ego.lane)
        others = [v for v in base.road.vehicles if v is not ego] + list(base.road.objects)
        frame = Frame(state.xy, state.heading_rad, (ego.LENGTH, ego.WIDTH), traffic_boxes(others), state.offset_m)
        scene = partial(self._scene_facts, road, ego, others, state) if self._reads_scene else None
        self.ego_state, self.measurements = state, rig.measure(frame, self._steps, self._rng, scene)
        values = observe(self.sensors, state, self.measurements)
        if self._merges:
            return {**observation, **values}
        if self._original_key is not None:
            return {self._original_key: observation, **values}
        return values

    def _scene_facts(self, road: NetworkRoad, ego, others: list, state: EgoState, measured: Measurements) -> SceneFacts:
        lane_index, conditions = ego.lane_index, self.settings.conditions
        ego_lane = road.order_of(lane_index)
        lanes = np.array([road.order_of(v.lane_index) for v in others], dtype=int)
        gap_m, closing_mps, left, right = traffic_facts(ego, others, measured.frame.traffic, lanes, ego_lane)
        parallel_lanes = road.road_lanes[lane_index[:2]]
        if parallel_lanes > MAX_CAPTIONED_LANES:
            raise RoadUnavailable(
                f"{type(self).__name__}: the ego's road has {parallel_lanes} parallel lanes; the captions name "
                f"1 to {MAX_CAPTIONED_LANES} (allowed: at most {MAX_CAPTIONED_LANES} lanes side by side for the "
                "semantic and safety sensors; the camera, LiDAR and PID work on any)"
            )
        return SceneFacts(
            step=measured.step,
            lanes=parallel_lanes,
            lane_width_m=state.lane_width_m,
            ego_lane=ego_lane,
            curvature_ahead_1pm=road.curvature_ahead_1pm(lane_index, state.lane_s_m),
            leader_gap_m=gap_m,
            leader_closing_mps=closing_mps,
            cars_left=left,
            cars_right=right,
            guardrails=False,
            lighting=conditions.lighting,
            weather=conditions.weather,
            marking_wear=conditions.marking_wear,
            offset_m=state.offset_m,
            lidar_min_m=float(measured.lidar_m.min()),
        )


class _OneKeyObservation(SensorObservation):
    """A :class:`SensorObservation` of the sensors that one observation key needs (``_sensors`` says which).

    :param env: as for :class:`SensorObservation`; ``settings``, ``keep_original`` and
        ``original_key`` too.
    """

    def __init__(
        self,
        env: gym.Env,
        settings: SensorSettings | Scenario | None = None,
        keep_original: bool = False,
        original_key: str = ORIGINAL_KEY,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self, settings=settings, keep_original=keep_original, original_key=original_key, _disable_deepcopy=True
        )
        super().__init__(env, self._sensors(_settings(settings)), settings, keep_original, original_key)

    @staticmethod
    def _sensors(settings: SensorSettings) -> list[Sensor]:
        raise NotImplementedError


class CameraObservation(_OneKeyObservation):
    """Adds ``image``: lkbench's bird's-eye camera, uint8 ``(3, H, W)``. Parameters as :class:`SensorObservation`'s."""

    @staticmethod
    def _sensors(settings: SensorSettings) -> list[Sensor]:
        return [ImageSensor(settings.camera.height_px, settings.camera.width_px)]


class LidarObservation(_OneKeyObservation):
    """Adds ``lidar``: the pseudo-LiDAR's ranges over its range, float32 ``(beams,)`` in [0, 1], beam 0 on the left."""

    @staticmethod
    def _sensors(settings: SensorSettings) -> list[Sensor]:
        return [LidarSensor(settings.lidar.beams)]


class PidObservation(_OneKeyObservation):
    """Adds ``pid``: the PID correction over its clip, float32 ``(1,)`` in [-1, 1] (``(2,)`` with the speed
    offset, ``pid.speed_target_kmh``).

    Its error is the Hough lane estimate of the camera frame (``pid.source: estimated``, rendered
    for it) or, with ``ground_truth`` and until a marking is seen, the ego's offset from its lane's
    centre. Parameters as :class:`SensorObservation`'s.
    """

    @staticmethod
    def _sensors(settings: SensorSettings) -> list[Sensor]:
        return [PidSensor(settings.pid.speed_target_kmh)]


class CaptionObservation(_OneKeyObservation):
    """Adds ``semantic`` (and, with ``semantic.mirror``, ``semantic_mirror``): the encoded caption of the frame.

    The ``template`` captioner writes from the scene's facts on the derived road (lane count and
    the ego's lane from the left, curvature ahead, the car ahead, traffic beside, conditions);
    ``info['caption']`` is the caption in force. Parameters as :class:`SensorObservation`'s.

    :raises lkbench.semantic.ModelUnavailableError: when ``blip`` weights are not available offline.
    """

    @staticmethod
    def _sensors(settings: SensorSettings) -> list[Sensor]:
        return semantic_sensors(settings)
