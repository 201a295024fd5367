"""The lane-keeping environment: highway-env's ``AbstractEnv`` driven by a scenario.

One step: the action sets a steering angle and a target speed (tracked by a proportional speed
controller every simulation substep), highway-env moves the traffic, the sensors measure once, and
the paper's reward and termination rules are applied to the readings. The reward uses the
ground-truth lateral offset; the Hough estimate feeds the PID feature and ``info``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import ActionType
from highway_env.envs.common.observation import ObservationType
from highway_env.road.road import Road
from highway_env.vehicle.kinematics import Vehicle

from lkbench import ENV_ID
from lkbench import road as roads
from lkbench.errors import InputError
from lkbench.levels import TrainingLevels, TrialLevels, check_level, level_scenario
from lkbench.reward import compute_reward
from lkbench.scenario import Scenario, load_scenario
from lkbench.sensors.camera import CameraRenderer
from lkbench.sensors.rig import Frame, Measurements, SensorRig, front_bumper_xy, traffic_boxes
from lkbench.sensors.scene import SceneFacts, SceneObserver
from lkbench.sensors.suite import (
    EgoState,
    Sensor,
    default_sensors,
    ego_state,
    observation_space,
    observe,
    reads_scene,
    reset_sensors,
    sensor_info,
)
from lkbench.termination import FAILURES, TRUNCATIONS, Counters, EndReason, StepFacts, end_reason
from lkbench.traffic_road import TrafficRoad

__all__ = ["LaneKeepingEnv", "LaneKeepingVehicle", "END_REASONS", "ENV_ID", "LEADER_RANGE_M", "make_env"]

SPEED_GAIN_PER_S = 1 / 0.6
"""Proportional gain of the speed controller (highway-env's ControlledVehicle uses the same)."""
MAX_ACCELERATION_MPS2 = 5.0
END_REASONS = tuple(reason.value for reason in EndReason)
"""Values of ``info['end_reason']`` (None while the episode goes on); see :mod:`lkbench.termination`."""
LEADER_RANGE_M = 60.0
"""``info['leader_gap_m']`` names the car ahead up to this gap (bumper to bumper, along the lane): 11 s of
headway at the 20 km/h target, as far as the template captions look for a leader."""


class LaneKeepingVehicle(Vehicle):
    """The ego car: a kinematic bicycle holding a steering angle and tracking a target speed."""

    def __init__(self, road: Road, position, heading: float = 0.0, speed: float = 0.0):
        super().__init__(road, position, heading, speed)
        self.steering_rad = 0.0
        self.target_speed_mps = speed

    def act(self, action: dict | None = None) -> None:
        """Called by highway-env every substep: hold the steering, servo the speed."""
        acceleration = SPEED_GAIN_PER_S * (self.target_speed_mps - self.speed)
        self.action = {
            "steering": self.steering_rad,
            "acceleration": float(np.clip(acceleration, -MAX_ACCELERATION_MPS2, MAX_ACCELERATION_MPS2)),
        }


class SteeringSpeedAction(ActionType):
    """Box(-1, 1, (2,)): a1 * max steering angle, target speed (a2 + 1) / 2 * v_max."""

    def __init__(self, env: LaneKeepingEnv, max_steering_rad: float, max_speed_kmh: float):
        super().__init__(env)
        self.max_steering_rad = max_steering_rad
        self.max_speed_mps = max_speed_kmh / 3.6

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    @property
    def vehicle_class(self):
        return LaneKeepingVehicle

    def act(self, action: np.ndarray) -> None:
        steer, speed = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
        self.controlled_vehicle.steering_rad = float(steer) * self.max_steering_rad
        self.controlled_vehicle.target_speed_mps = float(speed + 1.0) / 2.0 * self.max_speed_mps

    def to_action(self, steering_rad: float, target_speed_kmh: float) -> np.ndarray:
        """The normalised action that asks for this steering angle and target speed (clipped)."""
        return np.clip(
            np.array([steering_rad / self.max_steering_rad, 2.0 * target_speed_kmh / 3.6 / self.max_speed_mps - 1.0]),
            -1.0,
            1.0,
        ).astype(np.float32)


class SensorObservation(ObservationType):
    """Measures once per step and builds the observation dict from the env's sensor list."""

    def __init__(self, env: LaneKeepingEnv):
        super().__init__(env)

    def space(self) -> spaces.Dict:
        return observation_space(self.env.sensors)

    def observe(self) -> dict[str, np.ndarray]:
        return self.env._measure_and_observe()


class LaneKeepingEnv(AbstractEnv):
    """Lane keeping with traffic on a road built from a :class:`~lkbench.scenario.Scenario`.

    :param scenario: a loaded scenario, or a path / shipped scenario name to load.
    :param render_mode: ``None`` or ``"rgb_array"`` (the camera drawn at 4 times its resolution).
    :param sensors: the observation's sensors; default image, LiDAR and PID. Any object with the
        :class:`~lkbench.sensors.suite.Sensor` methods can be added.
    :param levels: for a scenario family, the levels its resets draw (:class:`~lkbench.levels.TrainingLevels`,
        default every training level; :class:`~lkbench.levels.TrialLevels`: a reset's seed picks the trial's level).
        Each reset builds its level's road, traffic and conditions; the spaces are the family's, the same on
        every level. ``reset(options={"level": K})`` drives level K.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario | str | Path = "curved-traffic",
        render_mode: str | None = None,
        sensors: Sequence[Sensor] | None = None,
        levels: TrainingLevels | TrialLevels | None = None,
    ):
        # OpenCV's thread pool costs more than it saves on images this small (measured: detect 0.45 -> 0.35 ms).
        cv2.setNumThreads(1)
        given = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.family = given if given.family is not None else None
        if levels is not None and self.family is None:
            raise InputError(f"levels: {given.source} is not a scenario family (allowed: a scenario with family)")
        self.levels = levels if levels is not None or self.family is None else TrainingLevels(self.family)
        self.level: int | None = None
        """The level of the episode under way (None: not a family)."""
        self.sensors = list(sensors) if sensors is not None else default_sensors(given)
        self._reads_scene = reads_scene(self.sensors)
        self._render_camera: CameraRenderer | None = None
        if self.family is None:
            self._build_road(given)
        else:  # the first reset (highway-env's, on construction) builds its level's road
            self.scenario = given  # the spaces and rates, the same on every level
        sc = self.scenario
        self._episode = -1
        self._start_seed: int | None = None
        self._reset_seed: int | None = None
        self._forced_start = None
        self._forced_level: int | None = None
        super().__init__(
            config={
                "simulation_frequency": sc.episode.simulation_hz,
                "policy_frequency": sc.episode.policy_hz,
                "neighbour_vehicles_connected_lanes": True,
            },
            render_mode=render_mode,
        )
        self.metadata = {**self.metadata, "render_fps": sc.episode.policy_hz}

    def _build_road(self, sc: Scenario) -> None:
        """The road of ``sc`` and what is measured on it: network, drawn geometry, sensor rig, scene facts."""
        self.scenario = sc
        self.network = roads.build_network(sc)
        self.geometry = roads.build_geometry(sc)
        self.pieces = len(self.network.graph)
        self.lane_starts_m = roads.cumulative_lengths_m(self.network, sc.road.lanes)
        self.rig = SensorRig(
            self.geometry,
            sc.camera,
            sc.conditions,
            sc.lidar,
            sc.lane_detector,
            sc.pid,
            1.0 / sc.episode.policy_hz,
            sc.road.lane_width_m,
        )
        self.scene_observer = SceneObserver(sc, self.lane_starts_m, self.geometry)
        self._render_camera = None

    def _next_level(self, seed: int | None) -> int:
        """The level of the episode a reset starts: a forced one, a test level by its seed, or a drawn one."""
        if self._forced_level is not None:
            return check_level(self._forced_level, "options['level']")
        if isinstance(self.levels, TrialLevels):
            # Evaluation seeds every trial; an unseeded reset (highway-env's own, on construction) stays put.
            return self.levels.level_of(seed) if seed is not None else (self.level or 0)
        assert isinstance(self.levels, TrainingLevels)
        return self.levels.draw(self.np_random)

    def define_spaces(self) -> None:
        """Our own action and observation types (highway-env's factories know only built-in names)."""
        self.action_type = SteeringSpeedAction(
            self, self.scenario.ego.max_steering_rad, self.scenario.ego.max_speed_kmh
        )
        self.observation_type = SensorObservation(self)
        self.action_space = self.action_type.space()
        self.observation_space = self.observation_type.space()

    # --- episode set-up -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset to a start pose; ``options={'start': StartPose}`` forces one (used by evaluation), and on a
        family ``options={'level': K}`` a level."""
        self._forced_start = (options or {}).get("start")
        self._forced_level = (options or {}).get("level")
        self._reset_seed = seed
        return super().reset(seed=seed, options=None)

    def _reset(self) -> None:
        if self.family is not None:
            level = self._next_level(self._reset_seed)
            if level != self.level:
                self._build_road(level_scenario(self.family, level))
            self.level = level
        sc = self.scenario
        if self._start_seed is None or self._reset_seed is not None:
            self._start_seed = int(self.np_random.integers(2**31))
            self._episode = -1
        self._episode += 1
        self.road = TrafficRoad(
            network=self.network,
            np_random=self.np_random,
            record_history=False,
            neighbour_vehicles_connected_lanes=True,
        )
        if self._forced_start is not None:
            start = self._forced_start
        elif sc.ego.start == "cyclic":
            start = roads.cyclic_start(sc, self._episode, self._start_seed)
        else:
            start = roads.random_start(sc, self.np_random)
        self.start_pose = start
        lane_index, local_s = roads.locate(self.network, start.s_m, start.lane)
        lane = self.network.get_lane(lane_index)
        ego = LaneKeepingVehicle(
            self.road,
            lane.position(local_s, start.lateral_m),
            heading=lane.heading_at(local_s) + start.heading_rad,
            speed=sc.ego.speed_kmh / 3.6,
        )
        ego.target_speed_mps = sc.ego.speed_kmh / 3.6
        self.road.vehicles.append(ego)
        self.vehicle = ego
        self.ego_lane = start.lane
        self.road.vehicles.extend(roads.add_traffic(self.road, sc, lane_index, local_s, self.np_random))
        self.route_start_m = self.route_position_m(ego.position, ego.heading)
        self.route_end_m = float(self.lane_starts_m[start.lane, -1])
        self._end_counters = Counters()
        self._end_judged_at_s: float | None = None
        self.end_reason: str | None = None
        self.rig.reset()
        reset_sensors(self.sensors)

    def route_position_m(self, position: np.ndarray, heading: float) -> float:
        """Arc length along the ego's assigned lane from the start of the road to ``position``."""
        lane, index = roads.lane_of(self.network, position, heading, self.ego_lane)
        s, _ = lane.local_coordinates(position)
        return float(self.lane_starts_m[self.ego_lane, int(index[0])] + s)

    def _route_progress_m(self) -> float:
        # The lane piece and arc length found by this step's _ego_state: no second lane search.
        return float(self.lane_starts_m[self.ego_lane, int(self._ego_lane_index[0])] + self._ego_lane_s)

    # --- one step ---------------------------------------------------------------------------
    def _ego_state(self) -> EgoState:
        ego = self.vehicle
        lane, self._ego_lane_index = roads.lane_of(self.network, ego.position, ego.heading, self.ego_lane)
        state = ego_state(ego, lane)
        self._ego_lane_s = state.lane_s_m
        return state

    def leader(self) -> tuple[float, float]:
        """``(gap_m, speed_mps)`` of the nearest vehicle ahead in the ego's lane, from the simulator's truth.

        The gap is bumper to bumper along the lane's longitudinal coordinate (arc length over the whole
        road; negative while the two overlap, i.e. have collided), the speed the leader's own; both NaN
        when no vehicle of the ego's lane is ahead within :data:`LEADER_RANGE_M`. A vehicle is in the
        lane that highway-env's closest-lane look-up gives it. Not ``road.neighbour_vehicles``: it
        searches the ego's lane piece and the next one only, and this road's pieces can be 30 m long.
        """
        ego = self.vehicle
        ego_s_m = self._route_progress_m()
        gap_m, speed_mps = math.inf, math.nan
        for other in self.road.vehicles:
            if other is ego or other.lane_index[2] != self.ego_lane:
                continue
            piece = int(other.lane_index[0])
            s_m = self.lane_starts_m[self.ego_lane, piece] + other.lane.local_coordinates(other.position)[0]
            if s_m <= ego_s_m:
                continue
            gap = s_m - ego_s_m - (ego.LENGTH + other.LENGTH) / 2
            if gap < gap_m:
                gap_m, speed_mps = gap, other.speed
        if gap_m > LEADER_RANGE_M:
            return math.nan, math.nan
        return float(gap_m), float(speed_mps)

    def traffic_boxes(self) -> np.ndarray:
        """(K, 5) rows [x, y, heading, length_m, width_m] of every vehicle but the ego."""
        return traffic_boxes([v for v in self.road.vehicles if v is not self.vehicle])

    def _frame(self, state: EgoState) -> Frame:
        ego = self.vehicle
        return Frame(state.xy, state.heading_rad, (ego.LENGTH, ego.WIDTH), self.traffic_boxes(), state.offset_m)

    def lidar_origin(self) -> np.ndarray:
        """The LiDAR sits at the centre of the front bumper."""
        return front_bumper_xy(self.vehicle.position, self.vehicle.heading, self.vehicle.LENGTH)

    def _measure_and_observe(self) -> dict[str, np.ndarray]:
        self._drop_finished_traffic()
        state = self._ego_state()
        frame = self._frame(state)
        self.ego_state = state
        # Read by the reward (its headway term) and by info: the car ahead, once a step.
        self._leader: tuple[float, float] = self.leader()  # (gap_m, speed_mps)
        step = int(round(self.time * self.scenario.episode.policy_hz))
        scene = (lambda measured: self._scene_facts(state, frame, measured)) if self._reads_scene else None
        self.measurements = self.rig.measure(frame, step, self.np_random, scene)
        # The reward, the termination rules and info read every reading, whatever the policy observes.
        self.measurements.take_all()
        return observe(self.sensors, state, self.measurements)

    def _scene_facts(self, state: EgoState, frame: Frame, measured: Measurements) -> SceneFacts:
        ego = self.vehicle
        return self.scene_observer.facts(
            step=measured.step,
            ego=ego,
            others=[v for v in self.road.vehicles if v is not ego],  # the rows of ``boxes``
            boxes=frame.traffic,
            ego_lane=self.ego_lane,
            piece=int(self._ego_lane_index[0]),
            lane_s_m=self._ego_lane_s,
            offset_m=state.offset_m,
            lidar_min_m=float(measured.lidar_m.min()),
        )

    def _drop_finished_traffic(self) -> None:
        """Traffic that has driven off the end of the road leaves the simulation (it cannot come back)."""
        last = roads.segment_nodes(self.pieces - 1)
        keep = []
        for v in self.road.vehicles:
            if v is not self.vehicle and v.lane_index[:2] == last:
                s, _ = v.lane.local_coordinates(v.position)
                if s > v.lane.length + 10.0:
                    continue
            keep.append(v)
        self.road.vehicles = keep

    def _judge_end(self) -> str | None:
        """This step's end reason, worked out once per step whichever hook asks first."""
        if self._end_judged_at_s == self.time:
            return self.end_reason
        self._end_judged_at_s = self.time
        sc, state = self.scenario, self.ego_state
        last_piece = int(self._ego_lane_index[0]) == self.pieces - 1
        facts = StepFacts(
            crashed=bool(self.vehicle.crashed),
            offset_m=state.offset_m,
            lateral_from_road_centre_m=roads.lane_lateral_m(sc, self.ego_lane) + state.offset_m,
            lidar_min_m=float(self.measurements.lidar_m.min()),
            speed_kmh=state.speed_kmh,
            at_road_end=last_piece
            and self._ego_lane_s >= (self.network.get_lane(self._ego_lane_index).length - self.vehicle.LENGTH / 2),
            time_s=float(self.time),
        )
        reason = end_reason(
            facts, self._end_counters, sc.termination, sc.road.half_width_m, sc.episode.duration_s, sc.episode.policy_hz
        )
        self.end_reason = reason.value if reason is not None else None
        return self.end_reason

    def _reward(self, action) -> float:
        total, self._reward_terms = compute_reward(
            self.ego_state.offset_m,
            self.ego_state.speed_kmh,
            float(self.measurements.lidar_m.min()),
            self._judge_end() in FAILURES,
            self.scenario.reward,
            self._leader[0],
        )
        return float(total)

    def _rewards(self, action) -> dict[str, float]:
        return dict(getattr(self, "_reward_terms", {}))

    def _is_terminated(self) -> bool:
        return self._judge_end() in FAILURES

    def _is_truncated(self) -> bool:
        return self._judge_end() in TRUNCATIONS

    def completion(self) -> float:
        """Fraction of the episode achieved: of its duration or of the road left at the start, whichever is more."""
        sc = self.scenario
        if self.end_reason in TRUNCATIONS:
            return 1.0
        road_left = max(self.route_end_m - self.route_start_m, 1e-6)
        driven = self._route_progress_m() - self.route_start_m
        return float(np.clip(max(self.time / sc.episode.duration_s, driven / road_left), 0.0, 1.0))

    def _info(self, obs, action=None) -> dict[str, Any]:
        state, measured = self.ego_state, self.measurements
        leader_gap_m, leader_speed_mps = self._leader
        return {
            "offset_m": state.offset_m,
            "speed_kmh": state.speed_kmh,
            "steering_rad": float(self.vehicle.steering_rad),
            "target_speed_kmh": float(self.vehicle.target_speed_mps * 3.6),
            "heading_error_rad": state.heading_error_rad,
            "lidar_min_m": float(measured.lidar_m.min()),
            # None without a leader: a NaN would make two equal infos unequal (gymnasium's checker compares them).
            "leader_gap_m": None if math.isnan(leader_gap_m) else leader_gap_m,
            "leader_speed_mps": None if math.isnan(leader_speed_mps) else leader_speed_mps,
            "estimated_offset_m": float(measured.lane.offset_m),
            "lane_found": bool(measured.lane.found),
            "pid_u": float(measured.pid_u),
            "crashed": bool(self.vehicle.crashed),
            "end_reason": getattr(self, "end_reason", None),
            "completion": self.completion() if self.time > 0 else 0.0,
            "time_s": float(self.time),
            "rewards": self._rewards(action),
            "caption": "",  # replaced by the semantic sensor's caption when there is one
            "level": self.level,
            # What the episode was driven in: a family's level changes them between episodes.
            "start_lane": int(self.ego_lane),
            "lane_width_m": float(self.scenario.road.lane_width_m),
            "lighting": self.scenario.conditions.lighting,
            "weather": self.scenario.conditions.weather,
            "marking_wear": float(self.scenario.conditions.marking_wear),
            **sensor_info(self.sensors),
        }

    # --- rendering --------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """The camera drawn at 4x resolution and half the metres per pixel (for videos)."""
        if self.render_mode != "rgb_array":
            return None
        if self._render_camera is None:
            cam = self.scenario.camera
            big = cam.model_copy(
                update={"width_px": cam.width_px * 4, "height_px": cam.height_px * 4, "m_per_px": cam.m_per_px / 2}
            )
            self._render_camera = CameraRenderer(self.geometry, big, self.scenario.conditions)
        ego = self.vehicle
        return self._render_camera.render(
            ego.position, ego.heading, (ego.LENGTH, ego.WIDTH), self.traffic_boxes(), np.random.default_rng(self.steps)
        )

    def close(self) -> None:
        self._render_camera = None


def make_env(scenario: Scenario | str | Path = "curved-traffic", **kwargs) -> LaneKeepingEnv:
    """Build the environment (same as ``gym.make(ENV_ID, scenario=...)`` without the wrappers)."""
    return LaneKeepingEnv(scenario, **kwargs)
