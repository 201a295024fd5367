"""The classical lane-keeping pipeline on the sensors (``pid-sensors``): the reference beside the oracle.

It sees what the learners see and nothing else: each step's observation (the camera image, the LiDAR
scan, the PID feature) and its own commands. Settings come from the scenario's sensing sections (the
camera, the LiDAR, the lane width the detector assumes, the actions' limits, the policy period, the
target speed), never from its road, its traffic or the simulator (:class:`SensorSpec` holds no more); on a
scenario family, from the level it drives (the registry builds one controller per level).

Perception: lkbench's own Hough detector (:mod:`lkbench.sensors.lane_detector`) on the observation's
image, unsmoothed, gives each frame's lane offset, heading error and, where the paint allows, the
curvature. A filter (:class:`LaneTracker`) predicts the offset and heading error with the kinematic
bicycle from the car's own steering and speed, rejects a frame that contradicts the prediction (the
detector picks another lane's paint in about 1 % of the frames here), and blends the others in.
The car's speed is its own command passed through the speed servo's known law (:class:`SpeedModel`):
the learners observe no speedometer either.

Control: laterally the oracle's law (``baselines.classical``) on the estimates: the velocity is steered
to the lane tangent plus ``atan(-gain * offset / speed)``; longitudinally the intelligent driver model
behind the nearest LiDAR return in the lane ahead (:func:`gap_ahead_m`), whose closing speed comes from
the gap's change between steps. The PID feature is observed but not steered on: it is a smoothed,
clipped function of the same camera estimate, and of the ground truth while the detector has seen no
paint since the reset (``lkbench.sensors.rig``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from lkbench.env import MAX_ACCELERATION_MPS2, SPEED_GAIN_PER_S
from lkbench.scenario import Camera, Lidar, Scenario
from lkbench.sensors.lane_detector import LaneEstimate, make_lane_detector
from lkbench.sensors.lidar import LidarScanner

__all__ = [
    "SensorSpec",
    "SpeedModel",
    "LaneTracker",
    "object_returns",
    "gap_ahead_m",
    "SensorLaneKeeper",
    "sensor_lane_keeper",
    "LATERAL_GAIN_PER_S",
    "TRACKER_NOISE_SCALE",
    "TIME_HEADWAY_S",
]

# Tuned once (results/pid-sensors-tuning/): curved-traffic, standard camera, 8 trials seeded 0-7, 3 x 3 x 3 grid.
LATERAL_GAIN_PER_S = 2.0
"""Rate at which the lateral offset is closed (the Stanley gain of the oracle's law, which uses 1.5) [1/s]."""
TRACKER_NOISE_SCALE = 0.5
"""The lane tracker's assumed frame noise, in units of :data:`FRAME_NOISE` (larger: trusts the frames less)."""
TIME_HEADWAY_S = 1.5
"""IDM's desired time gap to the car ahead."""

MIN_GAP_M = 6.0
"""IDM's jam distance, bumper to bumper: the oracle's; 4 m above the LiDAR-proximity rule's 2 m."""
COMFORT_ACC_MPS2 = 2.0
COMFORT_DEC_MPS2 = 3.0
FRAME_NOISE = (0.04, 0.02, 0.01)
"""Standard deviation of one frame's offset [m], heading error [rad] and curvature [1/m] in clear weather
(the detector's 95th percentile errors on curved-traffic: 0.04 m, 0.013 rad; curvature ~0.01 1/m)."""
STEP_NOISE = (0.01, 0.005, 0.003)
"""Standard deviation the prediction gains per policy period: a curvature that is wrong by 0.005 1/m turns
the heading by ~0.003 rad a period at 20 km/h; the curvature itself jumps where a curve begins."""
START_SPREAD = (0.5, 0.1, 0.03)
"""Standard deviation of the first frame's estimate (a random start: +-0.4 m, +-0.05 rad)."""
GATE_SIGMAS = 4.0
"""A frame further than this many standard deviations of the innovation from the prediction is rejected."""
FRAMES_AGREE = (0.15, 0.05)
"""Two frames in a row agree when their offsets [m] and heading errors [rad] differ by no more (the car's
motion in between taken out): the detector's outliers are 0.3-2.2 m and 0.3-0.5 rad off, its other
frames within 0.04 m and 0.013 rad of the truth in 95 % of the cases."""
FRAMES_TO_START = 2
"""Frames in a row that agree with each other before the first estimate: one frame may be another lane's paint."""
FRAMES_TO_RESTART = 3
"""Rejected frames in a row that agree with each other and replace the estimate (the filter went wrong)."""
MAX_CURVATURE_1PM = 1.0 / 25.0
"""The tightest curve the detector expects (its MIN_CURVE_RADIUS_M): a larger curvature is noise."""
CORRIDOR_HALF_WIDTH_M = 1.5
"""A LiDAR return within this of the lane's centre line ahead is in the ego's lane: the ego's half width and
0.5 m; a car in the next lane shows its near side 3 m from it, the road's edge 3.5 m."""
RUN_BREAK_M = 1.0
"""Returns of neighbouring beams closer than this to each other belong to one object."""
MAX_OBJECT_M = 6.0
"""A run of returns longer than this is the road's edge: a car is 5 m long and 2 m wide."""
GAP_JUMP_M = 3.0
"""A gap that changes by more than this in one step is another object: its closing speed starts at 0."""
CLOSING_GAIN = 0.5
"""Weight of one step's gap change in the running closing speed."""


@dataclass(frozen=True)
class SensorSpec:
    """What the pipeline knows of its car and sensors: settings, no state of the world.

    :param camera: the camera the observation's image comes from.
    :param lane_width_m: the lane width the detector assumes with one side seen (the PID feature's too).
    :param lidar: the LiDAR's beams, field of view and range.
    :param dt_s: the policy period; ``substeps`` simulation steps make one.
    :param max_steering_rad: steering at action +-1; ``max_speed_mps`` target speed at action +1.
    :param start_speed_mps: the speed every episode starts at (the speed model's first value).
    :param target_speed_mps: the cruising speed wanted (the reward's target).
    :param length_m: the car's length: the bicycle model's wheelbase and where the LiDAR sits (front bumper).
    """

    camera: Camera
    lane_width_m: float
    lidar: Lidar
    dt_s: float
    substeps: int
    max_steering_rad: float
    max_speed_mps: float
    start_speed_mps: float
    target_speed_mps: float
    length_m: float = Vehicle.LENGTH

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SensorSpec:
        """The sensing and action settings of ``scenario``; its road, traffic and conditions are left behind."""
        episode = scenario.episode
        return cls(
            camera=scenario.camera,
            lane_width_m=scenario.road.lane_width_m,
            lidar=scenario.lidar,
            dt_s=1.0 / episode.policy_hz,
            substeps=episode.simulation_hz // episode.policy_hz,
            max_steering_rad=scenario.ego.max_steering_rad,
            max_speed_mps=scenario.ego.max_speed_kmh / 3.6,
            start_speed_mps=scenario.ego.speed_kmh / 3.6,
            target_speed_mps=scenario.reward.v_target_kmh / 3.6,
        )


class SpeedModel:
    """The car's speed from its own target-speed commands: the environment's servo, integrated as it is.

    :param spec: the start speed and the policy period's substeps.
    """

    def __init__(self, spec: SensorSpec):
        self.spec = spec
        self.speed_mps = spec.start_speed_mps

    def reset(self) -> None:
        self.speed_mps = self.spec.start_speed_mps

    def step(self, target_speed_mps: float) -> list[float]:
        """Advance one policy period under ``target_speed_mps``; returns the speed at the start of each substep."""
        dt_s = self.spec.dt_s / self.spec.substeps
        speeds = []
        for _ in range(self.spec.substeps):
            speeds.append(self.speed_mps)
            acceleration = SPEED_GAIN_PER_S * (target_speed_mps - self.speed_mps)
            self.speed_mps += float(np.clip(acceleration, -MAX_ACCELERATION_MPS2, MAX_ACCELERATION_MPS2)) * dt_s
        return speeds


class LaneTracker:
    """A Kalman filter of the ego's offset and heading error in its lane and of the lane's curvature.

    State ``[offset_m, heading_error_rad, curvature_1pm]``. Between frames it moves with the kinematic
    bicycle under the car's own steering and speed (the curvature as a random walk), its uncertainty
    growing by the process noise; each frame's unsmoothed offset and heading error (and curvature, where
    the detector fitted one) correct it, unless they lie further from the prediction than
    :data:`GATE_SIGMAS` standard deviations of the innovation: another lane's paint, rain or fog (the
    detector's outliers are 0.3-4 m off). While frames are rejected or missing the uncertainty grows, so
    the next consistent frames are taken in with more weight.

    No single frame decides what the filter believes: the estimate starts from :data:`FRAMES_TO_START`
    frames in a row that agree with each other (within :data:`FRAMES_AGREE`, moved by the car's motion in
    between), and it is replaced by :data:`FRAMES_TO_RESTART` rejected frames in a row that agree with
    each other (the filter, not the camera, has gone wrong). Signs are highway-env's: right of the
    centre +, heading to the right of the lane +, right turns +.

    :param length_m: the car's length (its bicycle turns about its centre, half of it from each axle).
    :param noise_scale: the frames' assumed noise, in units of :data:`FRAME_NOISE` (larger: smoother, slower).
    """

    def __init__(self, length_m: float, noise_scale: float = TRACKER_NOISE_SCALE):
        self.length_m = length_m
        self.frame_variance = (noise_scale * np.asarray(FRAME_NOISE)) ** 2
        self.reset()

    def reset(self) -> None:
        """Nothing known: the next frames with paint that agree start the estimate."""
        self.state = np.zeros(3)
        self.covariance = np.diag(np.asarray(START_SPREAD) ** 2)
        self.known = False
        self.rejected = 0
        self.rival: np.ndarray | None = None  # what the frames the filter did not take say, moved as the car moves
        self.rival_frames = 0

    @property
    def offset_m(self) -> float:
        return float(self.state[0])

    @property
    def heading_error_rad(self) -> float:
        return float(self.state[1])

    @property
    def curvature_1pm(self) -> float:
        return float(self.state[2])

    def predict(self, steering_rad: float, speeds_mps: list[float], dt_s: float) -> None:
        """Move the estimate through one policy period held at ``steering_rad``, one substep per speed."""
        beta = math.atan(math.tan(steering_rad) / 2.0)
        yaw_per_m = math.sin(beta) / (self.length_m / 2.0)
        step_variance = np.asarray(STEP_NOISE) ** 2 / len(speeds_mps)
        for speed in speeds_mps:
            heading = self.state[1]
            jacobian = np.array(
                [[1.0, speed * math.cos(heading + beta) * dt_s, 0.0], [0.0, 1.0, -speed * dt_s], [0.0, 0.0, 1.0]]
            )
            self.state = self._moved(self.state, beta, yaw_per_m, speed * dt_s)
            self.covariance = jacobian @ self.covariance @ jacobian.T + np.diag(step_variance)
            if self.rival is not None:
                self.rival = self._moved(self.rival, beta, yaw_per_m, speed * dt_s)

    @staticmethod
    def _moved(state: np.ndarray, beta: float, yaw_per_m: float, distance_m: float) -> np.ndarray:
        """``state`` after the car drives ``distance_m`` with slip angle ``beta``."""
        offset, heading, curvature = state
        # Position first with the heading at the substep's start, then the heading: highway-env's order.
        return np.array(
            [offset + distance_m * math.sin(heading + beta), heading + distance_m * (yaw_per_m - curvature), curvature]
        )

    def correct(self, estimate: LaneEstimate) -> bool:
        """Take one frame's unsmoothed estimate; whether it was taken (not found or rejected: the prediction stays)."""
        if not estimate.found or estimate.heading_error_rad is None:
            return False
        measured = [estimate.offset_m, estimate.heading_error_rad]
        rows = [0, 1]
        if estimate.curvature_1pm is not None:
            measured.append(float(np.clip(estimate.curvature_1pm, -MAX_CURVATURE_1PM, MAX_CURVATURE_1PM)))
            rows.append(2)
        if not self.known:
            return self._challenge(np.asarray(measured), FRAMES_TO_START)
        innovation = np.asarray(measured) - self.state[rows]
        innovation_cov = self.covariance[np.ix_(rows, rows)] + np.diag(self.frame_variance[rows])
        # The gate reads the offset and heading only: the curvature is the noisiest and is not what goes wrong.
        lateral = innovation[:2] @ np.linalg.solve(innovation_cov[:2, :2], innovation[:2])
        if lateral > GATE_SIGMAS**2:
            self.rejected += 1
            return self._challenge(np.asarray(measured), FRAMES_TO_RESTART)
        gain = self.covariance[:, rows] @ np.linalg.inv(innovation_cov)
        self.state = self.state + gain @ innovation
        self.state[2] = float(np.clip(self.state[2], -MAX_CURVATURE_1PM, MAX_CURVATURE_1PM))
        self.covariance = (np.eye(3) - gain @ np.eye(3)[rows]) @ self.covariance
        self.rejected, self.rival, self.rival_frames = 0, None, 0
        return True

    def _challenge(self, measured: np.ndarray, frames_needed: int) -> bool:
        """A frame the filter did not take joins the rival estimate, which replaces the filter's once
        ``frames_needed`` frames in a row agree; whether it did now."""
        agrees = self.rival is not None and bool(
            np.all(np.abs(measured[:2] - self.rival[:2]) <= np.asarray(FRAMES_AGREE))
        )
        frame = np.append(measured, self.state[2])[:3]  # without a fitted curvature: the filter's
        self.rival, self.rival_frames = frame, (self.rival_frames + 1 if agrees else 1)
        if self.rival_frames < frames_needed:
            return False
        self.state, self.covariance = frame, np.diag(np.asarray(START_SPREAD) ** 2)
        self.known, self.rejected, self.rival, self.rival_frames = True, 0, None, 0
        return True


def object_returns(ranges_m: np.ndarray, angles_rad: np.ndarray, range_m: float) -> np.ndarray:
    """(B,) mask of the beams that hit an object no longer than a car, not the road's edge.

    Neighbouring beams whose returns lie within :data:`RUN_BREAK_M` of each other hit one thing; a run of
    them that spans more than :data:`MAX_OBJECT_M` is a kerb or a guardrail (a car, seen from any side,
    spans at most its length and width), a run of one beam is a kerb seen at a grazing angle, where the
    returns of neighbouring beams lie metres apart (a car's 2 m rear takes two 1-degree beams up to 57 m).
    """
    hit = ranges_m < range_m
    points = np.stack([ranges_m * np.cos(angles_rad), ranges_m * np.sin(angles_rad)], axis=1)
    joined = hit[1:] & hit[:-1] & (np.linalg.norm(np.diff(points, axis=0), axis=1) < RUN_BREAK_M)
    run = np.concatenate([[0], np.cumsum(~joined)])  # run id of every beam
    first = np.full(run[-1] + 1, len(run))
    last = np.zeros(run[-1] + 1, dtype=int)
    np.minimum.at(first, run, np.arange(len(run)))
    np.maximum.at(last, run, np.arange(len(run)))
    span_m = np.linalg.norm(points[last] - points[first], axis=1)
    return hit & (span_m[run] <= MAX_OBJECT_M) & (last - first >= 1)[run]


def gap_ahead_m(
    ranges_m: np.ndarray,
    angles_rad: np.ndarray,
    lane_line: tuple[float, float, float],
    behind_bumper_m: float,
    range_m: float,
    half_width_m: float = CORRIDOR_HALF_WIDTH_M,
) -> float:
    """The distance ahead of the front bumper to the nearest object in the ego's lane (:func:`object_returns`),
    inf if none.

    :param ranges_m: (B,) ranges from the front bumper, beam angles ``angles_rad`` from the heading, right +;
        ``range_m`` (the LiDAR's range) where a beam hit nothing.
    :param lane_line: ``(offset_m, heading_error_rad, curvature_1pm)`` of the ego in its lane: the lane's
        centre line, ``x`` ahead of the car's centre, lies at ``-offset - heading_error x + curvature x^2 / 2``.
    :param behind_bumper_m: how far the car's centre is behind the LiDAR.
    :param half_width_m: returns within this of the centre line count.
    """
    offset_m, heading_error_rad, curvature_1pm = lane_line
    ahead_m = ranges_m * np.cos(angles_rad)
    right_m = ranges_m * np.sin(angles_rad)
    from_centre_m = ahead_m + behind_bumper_m
    centre_line_m = -offset_m - heading_error_rad * from_centre_m + 0.5 * curvature_1pm * from_centre_m**2
    in_lane = object_returns(ranges_m, angles_rad, range_m) & (ahead_m > 0.0)
    in_lane &= np.abs(right_m - centre_line_m) < half_width_m
    return float(ahead_m[in_lane].min()) if in_lane.any() else math.inf


class SensorLaneKeeper:
    """Drives from the observation alone; call it as ``act(obs)`` (or ``act(obs, env)``: ``env`` is never read).

    :param spec: the camera, LiDAR and action settings (:meth:`SensorSpec.from_scenario`).
    :param lateral_gain_per_s: rate at which a lateral offset is closed (Stanley gain).
    :param tracker_noise_scale: the lane tracker's assumed frame noise (:data:`TRACKER_NOISE_SCALE`).
    :param time_headway_s: IDM's desired time gap to the car ahead.
    """

    def __init__(
        self,
        spec: SensorSpec,
        lateral_gain_per_s: float = LATERAL_GAIN_PER_S,
        tracker_noise_scale: float = TRACKER_NOISE_SCALE,
        time_headway_s: float = TIME_HEADWAY_S,
    ):
        self.spec = spec
        self.lateral_gain_per_s = lateral_gain_per_s
        self.time_headway_s = time_headway_s
        # Its own detector on the observation's image, unsmoothed: the tracker does the smoothing.
        self.detector = make_lane_detector(spec.camera, spec.lane_width_m, ema_alpha=1.0)
        self.tracker = LaneTracker(spec.length_m, tracker_noise_scale)
        self.speed = SpeedModel(spec)
        self.beam_angles_rad = LidarScanner(spec.lidar).angles_rad
        self.reset()

    def reset(self) -> None:
        """Forget the episode: the lane estimate, the speed (back to the start speed), the last gap."""
        self.detector.reset()
        self.tracker.reset()
        self.speed.reset()
        self.gap_m = math.inf
        self.closing_mps = 0.0
        self.started = False

    def __call__(self, obs: dict[str, np.ndarray], env: object = None) -> np.ndarray:
        """The action for this observation (``image``, ``lidar``), and the models moved through its period."""
        spec = self.spec
        self.tracker.correct(self.detector.detect(np.ascontiguousarray(np.transpose(obs["image"], (1, 2, 0)))))
        self._measure_gap(np.asarray(obs["lidar"], dtype=float) * spec.lidar.range_m)
        steering_rad = self.steering_rad()
        target_speed_mps = self.target_speed_mps()
        self.tracker.predict(steering_rad, self.speed.step(target_speed_mps), spec.dt_s / spec.substeps)
        self.started = True
        return np.clip(
            [steering_rad / spec.max_steering_rad, 2.0 * target_speed_mps / spec.max_speed_mps - 1.0], -1.0, 1.0
        ).astype(np.float32)

    def _measure_gap(self, ranges_m: np.ndarray) -> None:
        t = self.tracker
        gap_m = gap_ahead_m(
            ranges_m,
            self.beam_angles_rad,
            (t.offset_m, t.heading_error_rad, t.curvature_1pm),
            self.spec.length_m / 2,
            self.spec.lidar.range_m,
        )
        change_m = gap_m - self.gap_m
        if not self.started or not math.isfinite(change_m) or abs(change_m) > GAP_JUMP_M:
            self.closing_mps = 0.0
        else:
            self.closing_mps += CLOSING_GAIN * (-change_m / self.spec.dt_s - self.closing_mps)
        self.gap_m = gap_m

    def steering_rad(self) -> float:
        """Steering that points the velocity at the lane tangent (half a period ahead) corrected for the offset."""
        t, spec = self.tracker, self.spec
        if not t.known:
            return 0.0  # no paint seen since the reset: hold straight
        speed = max(self.speed.speed_mps, 1.0)
        desired = (
            math.atan(-self.lateral_gain_per_s * t.offset_m / speed)
            - t.heading_error_rad
            + t.curvature_1pm * speed * spec.dt_s / 2.0
        )
        beta_max = math.atan(math.tan(spec.max_steering_rad) / 2.0)
        return math.atan(2.0 * math.tan(float(np.clip(desired, -beta_max, beta_max))))

    def target_speed_mps(self) -> float:
        """IDM behind the nearest return in the lane ahead, as the target the speed servo tracks."""
        v = self.speed.speed_mps
        free = 1.0 - (v / max(self.spec.target_speed_mps, 0.1)) ** 4
        interaction = 0.0
        if math.isfinite(self.gap_m):
            wanted_m = (
                MIN_GAP_M
                + v * self.time_headway_s
                + v * self.closing_mps / (2.0 * math.sqrt(COMFORT_ACC_MPS2 * COMFORT_DEC_MPS2))
            )
            interaction = (max(wanted_m, 0.0) / max(self.gap_m, 0.1)) ** 2
        acceleration = COMFORT_ACC_MPS2 * (free - interaction)
        # The servo accelerates at SPEED_GAIN_PER_S * (target - v): invert it.
        return max(0.0, v + acceleration / SPEED_GAIN_PER_S)


def sensor_lane_keeper(scenario: Scenario) -> SensorLaneKeeper:
    """The ``pid-sensors`` controller of ``scenario``'s sensors (what the registry's row builds)."""
    return SensorLaneKeeper(SensorSpec.from_scenario(scenario))
