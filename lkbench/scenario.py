"""Scenario files: the YAML schema, ``extends``, defaults and validation errors with field paths.

A scenario is validated once, at the boundary, into typed frozen objects; everything below this
module trusts them. Every problem found in a file is reported as one line
``FILE: field.path[index].name: what is wrong (what is allowed)``.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import ErrorDetails

from lkbench.errors import InputProblems

__all__ = [
    "InputProblems",
    "Scenario",
    "ScenarioError",
    "SensorSettings",
    "load_scenario",
    "scenario_from_dict",
    "shipped_scenarios",
    "format_errors",
    "deep_merge",
    "SCENARIO_DIR",
    "traffic_capacity",
    "TRAFFIC_SPACING_M",
    "EGO_CLEARANCE_M",
    "TRAFFIC_END_MARGIN_M",
]


def _shipped_folder() -> Path:
    # A wheel installs the repository's top-level scenarios/ as lkbench/scenarios/ (pyproject.toml's
    # package-dir); a source checkout, editable install included, has them beside the package.
    package = Path(__file__).resolve().parent
    installed = package / "scenarios"
    return installed if installed.is_dir() else package.parent / "scenarios"


SCENARIO_DIR = _shipped_folder()
"""Folder of the scenarios shipped with lkbench."""

PAPER_M_PER_PX = 5.0 / 235.0
"""The paper's own pixel-to-metre factor (a 5 m lane spans 235 px), used to convert its thresholds."""


Lighting = Literal["day", "dusk", "night"]
Weather = Literal["clear", "rain", "fog"]
Behavior = Literal["idm", "aggressive", "defensive"]


class ScenarioError(InputProblems):
    """A scenario could not be loaded."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Straight(_Strict):
    """A straight piece of road."""

    length_m: float = Field(gt=0, le=5000)


class Arc(_Strict):
    """A circular piece of road; ``radius_m`` is the radius of the road's centre line."""

    radius_m: float = Field(gt=0, le=10000)
    angle_deg: float = Field(gt=0, le=360)
    direction: Literal["left", "right"]


class Segment(_Strict):
    """One entry of ``road.segments``: exactly one of ``straight`` or ``arc``."""

    straight: Straight | None = None
    arc: Arc | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Segment:
        if (self.straight is None) == (self.arc is None):
            raise ValueError("a segment needs exactly one of 'straight' or 'arc'")
        return self

    @property
    def length_m(self) -> float:
        """Length of the road centre line along this segment."""
        if self.straight is not None:
            return self.straight.length_m
        assert self.arc is not None  # exactly one of the two (validated)
        return self.arc.radius_m * math.radians(self.arc.angle_deg)


MAX_ROAD_LENGTH_M = 10_000.0
"""Longest road: the camera and LiDAR sample its boundaries every metre (a 10 km road previews in ~7 s);
a 60 s episode at 30 km/h drives 500 m of it."""


class Road(_Strict):
    """Road layout: lanes, markings, guardrails and the chain of segments."""

    lanes: int = Field(default=2, ge=1, le=6)
    lane_width_m: float = Field(default=4.0, ge=2.5, le=6.0)
    guardrails: bool = False
    shoulder_m: float = Field(default=1.5, ge=0.0, le=5.0)
    """Paved strip beyond each outer marking; the kerb or guardrail stands at its outer edge.

    1.5 m puts the kerb 3.5 m from a 4 m lane's centre, the middle of the paper's LiDAR bonus band
    [3, 4] m, so the reward peaks on the centre (`lkbench scenario reward-profile`); 1 m put it at
    the band's edge and the learners 0.15-0.2 m inwards."""
    speed_limit_kmh: float = Field(default=30.0, gt=0, le=200)
    segments: list[Segment] = Field(min_length=1, max_length=200)
    """At most 200: every segment becomes highway-env lane pieces that each step searches and
    ``preview`` draws (200 arcs take ~4 s to preview on 2 cores, 1,000 over 20 s)."""

    @property
    def half_width_m(self) -> float:
        """Distance from the road centre line to the kerb or guardrail."""
        return self.lanes * self.lane_width_m / 2 + self.shoulder_m

    @model_validator(mode="after")
    def _arcs_fit(self) -> Road:
        if self.length_m > MAX_ROAD_LENGTH_M:
            raise ValueError(
                f"segments: the road is {self.length_m:.0f} m long (allowed: <= {MAX_ROAD_LENGTH_M:.0f} m "
                "in all; the LiDAR, the camera and preview work over the whole road)"
            )
        for i, seg in enumerate(self.segments):
            if seg.arc is not None and seg.arc.radius_m <= self.half_width_m + 1.0:
                raise ValueError(
                    f"segments[{i}].arc.radius_m: {seg.arc.radius_m:g} is too tight for a road "
                    f"{2 * self.half_width_m:g} m wide (allowed: > {self.half_width_m + 1.0:g})"
                )
        return self

    @property
    def length_m(self) -> float:
        """Length of the whole road centre line."""
        return sum(seg.length_m for seg in self.segments)


TRAFFIC_SPACING_M = 12.0
"""Least distance between the centres of two vehicles placed in one lane at a reset."""
EGO_CLEARANCE_M = 15.0
"""Least distance between the ego's start and a vehicle placed in its lane."""
TRAFFIC_END_MARGIN_M = 20.0
"""Vehicles are placed on the route's first length minus this, so none starts at the very end."""


def traffic_capacity(length_m: float, lanes: int) -> int:
    """The most vehicles a reset always places on a road of ``length_m`` with ``lanes`` lanes, wherever the
    ego starts and however the earlier ones fell: each placed vehicle blocks at most twice the spacing of
    placement room (each car's centre rules out a stretch of 2 * spacing), the ego twice its clearance, so
    the next one finds room while what is left is positive."""
    room_m = lanes * max(length_m - TRAFFIC_END_MARGIN_M, 1.0) - 2 * EGO_CLEARANCE_M
    return max(0, math.ceil(room_m / (2 * TRAFFIC_SPACING_M)))


class Traffic(_Strict):
    """IDM-driven vehicles sharing the road with the ego car."""

    vehicles: int = Field(default=0, ge=0, le=50)
    """At most 50: highway-env's traffic step is quadratic in vehicles (16 cost ~4 ms a step, 50 ~30 ms,
    100 ~80 ms: a 100,000-step training run would spend over two hours in traffic alone)."""
    speed_kmh: tuple[float, float] = (15.0, 25.0)
    behavior: Behavior = "idm"
    lane_changes: bool = False
    """Let traffic change lanes (MOBIL); off by default so the ego's lane is only entered from behind."""

    @field_validator("speed_kmh")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        low, high = value
        if low < 0 or high > 200:
            raise ValueError(f"[{low:g}, {high:g}] out of range (allowed: 0 <= min <= max <= 200)")
        if low > high:
            raise ValueError(f"min {low:g} is above max {high:g} (allowed: [min, max] with min <= max)")
        return value


class Ego(_Strict):
    """The controlled car: start poses and the action scaling."""

    speed_kmh: float = Field(default=15.0, ge=0, le=200)
    start: Literal["cyclic", "random"] = "cyclic"
    lane: int | None = Field(default=None, ge=0)
    """Start lane (0 = leftmost); none = every lane."""
    max_speed_kmh: float = Field(default=30.0, gt=0, le=200)
    """v_max: action a2 = 1 asks for this target speed."""
    max_steering_rad: float = Field(default=0.8, gt=0, le=1.2)
    """Action a1 = 1 steers this far (the authors' 0.8 rad)."""


class Episode(_Strict):
    """Episode length and the policy and simulation rates."""

    duration_s: float = Field(default=60.0, gt=0, le=3600)
    policy_hz: int = Field(default=10, ge=1, le=100)
    simulation_hz: int = Field(default=10, ge=1, le=1000)

    @model_validator(mode="after")
    def _multiple(self) -> Episode:
        if self.simulation_hz % self.policy_hz:
            raise ValueError(
                f"simulation_hz {self.simulation_hz} is not a multiple of policy_hz {self.policy_hz} "
                "(allowed: simulation_hz = n * policy_hz)"
            )
        return self


class Conditions(_Strict):
    """Lighting, weather and paint wear: they change what the camera sees."""

    lighting: Lighting = "day"
    weather: Weather = "clear"
    marking_wear: float = Field(default=0.0, ge=0.0, le=1.0)


class Camera(_Strict):
    """The ego's camera: a heading-aligned bird's-eye view (``bev``) or a windscreen camera (``front``).

    ``m_per_px`` and ``ego_row_fraction`` shape the bird's-eye view only; ``height_m``, ``pitch_deg``
    and ``fov_deg`` the front view only (see :mod:`lkbench.sensors.camera`).
    """

    view: Literal["bev", "front"] = "bev"
    width_px: int = Field(default=96, ge=16, le=512)
    height_px: int = Field(default=96, ge=16, le=512)
    m_per_px: float = Field(default=0.3, gt=0.01, le=2.0)
    ego_row_fraction: float = Field(default=0.8, ge=0.5, le=1.0)
    """Row of the ego car's centre as a fraction of the image height from the top."""
    height_m: float = Field(default=1.3, ge=0.5, le=4.0)
    """Front view: height of the windscreen camera above the road."""
    pitch_deg: float = Field(default=5.0, ge=2.0, le=45.0)
    """Front view: angle of the optical axis below the horizon; the image is the road area just below the axis."""
    fov_deg: float = Field(default=90.0, ge=30.0, le=140.0)
    """Front view: horizontal field of view."""


class Lidar(_Strict):
    """Front pseudo-LiDAR: beams spread evenly over the field of view, centred on the heading."""

    beams: int = Field(default=180, ge=2, le=2048)
    fov_deg: float = Field(default=180.0, gt=0, le=360)
    range_m: float = Field(default=80.0, gt=0, le=500)


class LaneDetector(_Strict):
    """The paper's Hough pipeline on the camera image."""

    ema_alpha: float = Field(default=0.2, gt=0, le=1.0)
    """Weight of the newest estimate in the smoothing average (1 = no smoothing)."""


class Pid(_Strict):
    """The PID lateral-correction feature (never applied to steering). Gains are per metre."""

    kp: float = 0.4
    ki: float = 0.05
    kd: float = 0.1
    i_max: float = Field(default=1.0, gt=0)
    u_max: float = Field(default=0.8, gt=0)
    source: Literal["estimated", "ground_truth"] = "estimated"
    speed_target_kmh: float | None = Field(default=None, gt=0)
    """Not the authors' code: with a target, the feature gains the paper's text's speed offset, the ego's speed
    minus the target over the target, clipped to [-1, 1], as its second float (None: the correction alone)."""


class Headway(_Strict):
    """An opt-in reward term for keeping a safe time gap to the car ahead in the ego's lane (not the paper's)."""

    min_s: float = Field(default=1.5, gt=0)
    """The time headway (gap over the ego's speed) below which the term penalises; 0 at or above it."""
    weight: float = Field(default=0.3, ge=0)
    """Its weight in the reward's sum; the term runs from 0 (at ``min_s``) to -1 (touching)."""


class Reward(_Strict):
    """The paper's reward (its table), pixel thresholds converted at 0.02128 m/px."""

    variant: Literal["hybrid", "linear"] = "hybrid"
    w_lane: float = 0.3
    w_speed: float = 0.2
    w_lidar: float = 0.3
    w_center: float = 0.2
    d_lane_m: float = Field(default=100 * PAPER_M_PER_PX, gt=0)
    d_clip_m: float = Field(default=80 * PAPER_M_PER_PX, gt=0)
    k_center: float = 2.5
    v_target_kmh: float = Field(default=20.0, gt=0)
    d_mid_m: float = 8.0
    d_low_m: float = 4.0
    d_crit_m: float = 2.8
    b1: float = 5.0
    b2: float = 10.0
    b3: float = 2.0
    r_bonus: float = 5.0
    bonus_ranges_m: tuple[tuple[float, float], ...] = ((3.0, 4.0), (8.0, 10.0))
    lidar_scale: float = Field(default=10.0, gt=0)
    """The LiDAR term enters the sum divided by this (the authors' code)."""
    r_clip: float = Field(default=1.0, gt=0)
    r_fail: float = 3.0
    headway: Headway | None = None
    """Not the paper's: a term for keeping at least ``headway.min_s`` to the car ahead (None: the paper's reward)."""

    @model_validator(mode="after")
    def _ramp(self) -> Reward:
        # The LiDAR ramp runs from d_low_m (full penalty) up to d_mid_m (none): it divides by their difference.
        if not self.d_low_m < self.d_mid_m:
            raise ValueError(
                f"d_low_m: {self.d_low_m:g} is not below d_mid_m {self.d_mid_m:g} (allowed: d_low_m < d_mid_m, "
                "the near and far ends of the LiDAR ramp)"
            )
        return self


class Termination(_Strict):
    """When an episode ends early."""

    d_reset_m: float = Field(default=85 * PAPER_M_PER_PX, gt=0)
    """|lateral offset| above this ends the episode."""
    d_fail_m: float = Field(default=2.0, ge=0)
    fail_repeats: int = Field(default=3, ge=1)
    """Consecutive steps with LiDAR minimum under d_fail_m that end the episode."""
    stall_speed_kmh: float = Field(default=3.0, ge=0)
    """A car slower than this (walking pace) is stalling; 0 switches the stall rule off. Crawling above it
    still earns clearly less than driving: the speed term costs 0.11 a step at 5 km/h."""
    stall_s: float = Field(default=5.0, gt=0, le=3600)
    """Seconds of stalling in a row that end the episode as ``stalled`` (a failure: reward -r_fail).

    Without it a stopped, centred car earns 0.25 a step for the whole episode (lane and LiDAR terms,
    minus the speed term at 0 km/h) and never risks the failure penalty: more than half of what
    driving well earns, and a local optimum that learners find."""


class Semantic(_Strict):
    """The semantic channel: a captioner's words as a vector, and the VLM safety scorer.

    These settings say *how* the channel works; *whether* an agent observes it is the method's
    choice (``ppo-pid`` and ``ppo`` leave the semantic sensor out, ``vl-safe`` adds the scorer).
    """

    captioner: Literal["template", "blip", "learned"] = "template"
    """``template``: offline captions from the simulator's ground truth (an idealised VLM); ``blip``: BLIP;
    ``learned``: lkbench's small image-to-caption network, which reads the camera frame only."""
    model: str = "Salesforce/blip-image-captioning-base"
    """BLIP captioning checkpoint: a local folder, or a model id already in the Hugging Face cache. For
    ``learned``: a folder written by ``lkbench captioner train``; left at this default, the weights shipped
    with lkbench."""
    prompt: str = ""
    """Conditional prompt for ``blip`` ('' = unconditional); it is never part of the caption."""
    max_new_tokens: int = Field(default=20, ge=1, le=300)
    """Most tokens ``blip`` generates (greedy decoding)."""
    encoding: Literal["tokens", "embedding"] = "tokens"
    """``tokens``: ``length`` int token ids (the paper's); ``embedding``: an all-MiniLM-L6-v2 vector."""
    length: int = Field(default=32, ge=1, le=512)
    """Token ids per caption, padded or truncated (``tokens`` only)."""
    every_k_steps: int = Field(default=10, ge=1, le=100000)
    """Caption at reset and every K-th policy step; the last vector is reused in between."""
    cache_size: int = Field(default=256, ge=0, le=1000000)
    """Entries of the LRU cache keyed by frame content (0 = no cache)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where the models run; ``auto`` = cuda when present."""
    safety_scorer: Literal["template", "blip-itm"] = "template"
    """p(s) in [0, 1]: ``template`` from ground-truth risk, ``blip-itm`` from BLIP image-text matching."""
    safety_model: str = "Salesforce/blip-itm-base-coco"
    """BLIP image-text matching checkpoint for ``blip-itm`` (a local folder or a cached model id)."""
    mirror: bool = True
    """Also observe ``semantic_mirror``: the same channel on the left-right mirrored frame."""


class SensorSettings(_Strict):
    """The sensors' sections of a scenario, without a road: what lkbench's sensors are on any road.

    :class:`lkbench.wrappers.SensorObservation` measures with these on a highway-env environment's
    own road; :meth:`from_scenario` takes a scenario's.
    """

    conditions: Conditions = Conditions()
    camera: Camera = Camera()
    lidar: Lidar = Lidar()
    lane_detector: LaneDetector = LaneDetector()
    pid: Pid = Pid()
    semantic: Semantic = Semantic()
    source: str = Field(default="<sensors>", exclude=True)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SensorSettings:
        """A scenario's conditions, camera, LiDAR, lane detector, PID and semantic channel."""
        fields = {name: getattr(scenario, name) for name in cls.model_fields if name != "source"}
        return cls(**fields, source=scenario.source)


_Bound = TypeVar("_Bound", int, float)


def _checked_range(value: tuple[_Bound, _Bound], low: float, high: float) -> tuple[_Bound, _Bound]:
    """A ``[min, max]`` of a family: ordered and inside ``[low, high]``, the concrete field's own bounds."""
    first, last = value
    if first > last:
        raise ValueError(f"min {first:g} is above max {last:g} (allowed: [min, max] with min <= max)")
    if first < low or last > high:
        raise ValueError(f"[{first:g}, {last:g}] out of range (allowed: {low:g} <= min <= max <= {high:g})")
    return value


class ProceduralRoad(_Strict):
    """A road drawn afresh for every level: straights and left or right arcs chained until it is as long as
    the level's length (the last piece cut to fit), its heading kept within ``max_heading_deg`` of the
    start's so that it never winds back over itself."""

    length_m: tuple[float, float] = (380.0, 450.0)
    """The length of a level's road, [min, max] (the reference road is 411 m)."""
    straight_share: float = Field(default=0.35, ge=0.0, le=1.0)
    """Chance that a piece is a straight (else an arc, left or right)."""
    straight_length_m: tuple[float, float] = (20.0, 120.0)
    arc_radius_m: tuple[float, float] = (35.0, 150.0)
    arc_angle_deg: tuple[float, float] = (20.0, 90.0)
    max_heading_deg: float = Field(default=135.0, gt=0.0, le=360.0)

    @field_validator("length_m", "straight_length_m", "arc_radius_m", "arc_angle_deg")
    @classmethod
    def _positive(cls, value: tuple[float, float], info: Any) -> tuple[float, float]:
        bound = {"length_m": MAX_ROAD_LENGTH_M, "straight_length_m": 5000.0, "arc_radius_m": 10000.0}.get(
            info.field_name, 360.0
        )
        if value[0] <= 0:
            raise ValueError(f"min {value[0]:g} (allowed: > 0)")
        return _checked_range(value, 0.0, bound)

    @model_validator(mode="after")
    def _pieces(self) -> ProceduralRoad:
        shortest_arc_m = self.arc_radius_m[0] * math.radians(self.arc_angle_deg[0])
        shortest_piece_m = min(self.straight_length_m[0], shortest_arc_m)
        if self.length_m[1] / shortest_piece_m > 200:
            raise ValueError(
                f"length_m: up to {self.length_m[1]:g} m of pieces as short as {shortest_piece_m:.1f} m can take more "
                "than 200 segments (allowed: longer pieces or a shorter road)"
            )
        return self


class HeldOut(_Strict):
    """A combination of conditions kept out of the training levels (every field given must match)."""

    lighting: list[Lighting] | None = None
    weather: list[Weather] | None = None
    marking_wear: tuple[float, float] | None = None

    @field_validator("marking_wear")
    @classmethod
    def _wear(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        return None if value is None else _checked_range(value, 0.0, 1.0)

    @model_validator(mode="after")
    def _something(self) -> HeldOut:
        if self.lighting is None and self.weather is None and self.marking_wear is None:
            raise ValueError("an empty combination holds out every level (allowed: lighting, weather or marking_wear)")
        return self

    def holds(self, conditions: Conditions) -> bool:
        """Whether ``conditions`` are this combination."""
        wear = self.marking_wear
        return (
            (self.lighting is None or conditions.lighting in self.lighting)
            and (self.weather is None or conditions.weather in self.weather)
            and (wear is None or wear[0] <= conditions.marking_wear <= wear[1])
        )


_FAMILY_RANGES: dict[str, tuple[float, float]] = {
    "marking_wear": (0.0, 1.0),
    "lanes": (1, 6),
    "lane_width_m": (2.5, 6.0),
    "vehicles": (0, 50),
    "traffic_speed_kmh": (0.0, 200.0),
    "ego_speed_kmh": (0.0, 200.0),
}
"""A family's ``[min, max]`` fields and the bounds of the scenario fields they draw."""


class Family(_Strict):
    """What varies between the levels of a scenario family, and over what range. A field left out keeps the
    scenario's own value on every level; a list is drawn from with equal chances, a ``[min, max]`` uniformly
    (counts: every whole number in it)."""

    lighting: list[Lighting] | None = Field(default=None, min_length=1)
    weather: list[Weather] | None = Field(default=None, min_length=1)
    marking_wear: tuple[float, float] | None = None
    road: ProceduralRoad | None = None
    """The road itself, drawn per level (else the scenario's ``road.segments`` on every level)."""
    lanes: tuple[int, int] | None = None
    lane_width_m: tuple[float, float] | None = None
    guardrails: list[bool] | None = Field(default=None, min_length=1)
    vehicles: tuple[int, int] | None = None
    traffic_speed_kmh: tuple[float, float] | None = None
    """Bounds of a level's traffic speeds: each level draws its own [min, max] inside them."""
    behavior: list[Behavior] | None = Field(default=None, min_length=1)
    ego_speed_kmh: tuple[float, float] | None = None
    """The ego's speed at the start of each episode of the level."""
    hold_out: list[HeldOut] = Field(default_factory=list)
    """Combinations of conditions no training level has (the test levels keep them): compositional tests."""

    @field_validator(*_FAMILY_RANGES)
    @classmethod
    def _in_bounds(cls, value: tuple[float, float] | None, info: Any) -> tuple[float, float] | None:
        return None if value is None else _checked_range(value, *_FAMILY_RANGES[info.field_name])


class Scenario(_Strict):
    """A validated scenario. Build it with :func:`load_scenario` or :func:`scenario_from_dict`.

    With a ``family`` section it is a scenario family: each level (:mod:`lkbench.levels`) is this scenario
    with the family's fields drawn from the level's seed, and every level passes the checks a scenario does.
    """

    name: str = Field(pattern=r"^[a-z0-9-]+$")
    description: str = ""
    road: Road
    traffic: Traffic = Traffic()
    ego: Ego = Ego()
    episode: Episode = Episode()
    conditions: Conditions = Conditions()
    camera: Camera = Camera()
    lidar: Lidar = Lidar()
    lane_detector: LaneDetector = LaneDetector()
    pid: Pid = Pid()
    reward: Reward = Reward()
    termination: Termination = Termination()
    semantic: Semantic = Semantic()
    family: Family | None = None
    source: str = Field(default="<dict>", exclude=True)

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        if self.ego.lane is not None and self.ego.lane >= self.road.lanes:
            raise ValueError(f"ego.lane: {self.ego.lane} does not exist (allowed: 0..{self.road.lanes - 1})")
        if self.family is not None:
            _check_family(self)
            return self
        capacity = traffic_capacity(self.road.length_m, self.road.lanes)
        if self.traffic.vehicles > capacity:
            raise ValueError(
                f"traffic.vehicles: {self.traffic.vehicles} vehicles do not always fit on {self.road.length_m:.0f} m "
                f"of road with {self.road.lanes} lane(s) (allowed: at most {capacity} here, or a longer road or "
                "more lanes)"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved scenario as plain YAML-ready data (every default filled in)."""
        return self.model_dump(mode="json")


def _check_family(scenario: Scenario) -> None:
    """Refuse a family one of whose levels would not be a valid scenario: the tightest arc on the widest
    road, the most vehicles on the shortest road with the fewest lanes, the ego's lane on the fewest lanes."""
    family = scenario.family
    assert family is not None
    road = scenario.road
    lanes = family.lanes or (road.lanes, road.lanes)
    width_m = family.lane_width_m or (road.lane_width_m, road.lane_width_m)
    widest_half_m = lanes[1] * width_m[1] / 2 + road.shoulder_m
    if family.road is not None:
        if family.road.straight_share < 1 and family.road.arc_radius_m[0] <= widest_half_m + 1.0:
            raise ValueError(
                f"family.road.arc_radius_m: min {family.road.arc_radius_m[0]:g} is too tight for the widest road, "
                f"{2 * widest_half_m:g} m (allowed: > {widest_half_m + 1.0:g})"
            )
    else:
        tight = [seg.arc.radius_m for seg in road.segments if seg.arc is not None]
        if tight and min(tight) <= widest_half_m + 1.0:
            raise ValueError(
                f"family.lanes, family.lane_width_m: the widest road ({2 * widest_half_m:g} m) is too wide for "
                f"road.segments' arc of radius {min(tight):g} m (allowed: fewer or narrower lanes)"
            )
    if scenario.ego.lane is not None and scenario.ego.lane >= lanes[0]:
        raise ValueError(f"ego.lane: {scenario.ego.lane} does not exist on a level of {lanes[0]} lane(s)")
    shortest_m = family.road.length_m[0] if family.road is not None else road.length_m
    vehicles = family.vehicles[1] if family.vehicles is not None else scenario.traffic.vehicles
    capacity = traffic_capacity(shortest_m, lanes[0])
    if vehicles > capacity:
        raise ValueError(
            f"family.vehicles: {vehicles} vehicles do not always fit on the shortest level's road "
            f"({shortest_m:.0f} m, {lanes[0]} lane(s)) (allowed: at most {capacity}, or longer roads)"
        )


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation such as ``Optional[Arc]`` or ``list[Segment]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _field_model(root: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The model reached by following ``loc`` from ``root``, for listing allowed keys."""
    current: type[BaseModel] | None = root
    for part in loc:
        if isinstance(part, int) or current is None:
            continue
        field = current.model_fields.get(part)
        current = _model_in(field.annotation) if field else None
    return current


def _format_loc(loc: tuple) -> str:
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text


def _describe(error: ErrorDetails, root: type[BaseModel]) -> tuple[tuple, str]:
    """One validation error as (location, 'what is wrong (what is allowed)')."""
    loc = tuple(error["loc"])
    kind = error["type"]
    value = error.get("input")
    ctx = error.get("ctx", {})
    if kind == "extra_forbidden":
        parent = _field_model(root, loc[:-1])
        allowed = [k for k in (parent.model_fields if parent else {}) if k != "source"]
        hint = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        did_you_mean = f"; did you mean '{hint[0]}'?" if hint else ""
        return loc, f"unknown key (allowed: {', '.join(allowed)}){did_you_mean}"
    if kind == "missing":
        return loc, "required field is missing"
    if kind == "literal_error":
        return loc, f"{value!r} is not allowed (allowed: {ctx.get('expected', '')})"
    bounds = {
        "greater_than": "> {gt}",
        "greater_than_equal": ">= {ge}",
        "less_than": "< {lt}",
        "less_than_equal": "<= {le}",
    }
    if kind in bounds:
        limits = {k: f"{v:g}" if isinstance(v, (int, float)) else v for k, v in ctx.items()}
        return loc, f"{value!r} is out of range (allowed: {bounds[kind].format(**limits)})"
    if kind == "string_pattern_mismatch":
        return loc, f"{value!r} does not match (allowed: {ctx.get('pattern')})"
    if kind == "too_short":
        return loc, f"needs at least {ctx.get('min_length')} item(s)"
    if kind == "too_long":
        return loc, f"{ctx.get('actual_length')} items (allowed: at most {ctx.get('max_length')})"
    if kind == "value_error":
        message = str(ctx.get("error", error["msg"]))
        # Cross-field validators name their own sub-path as "path: message".
        head, sep, rest = message.partition(": ")
        if sep and " " not in head:
            sub = tuple(int(p) if p.isdigit() else p for p in head.replace("[", ".").replace("]", "").split("."))
            return loc + sub, rest
        return loc, message
    expected = {
        "int_type": "an integer",
        "int_parsing": "an integer",
        "int_from_float": "an integer",
        "float_type": "a number",
        "float_parsing": "a number",
        "bool_type": "true or false",
        "bool_parsing": "true or false",
        "string_type": "text",
        "list_type": "a list",
        "tuple_type": "a list",
        "model_type": "a mapping",
        "dict_type": "a mapping",
        "model_attributes_type": "a mapping",
    }.get(kind)
    if expected:
        return loc, f"{value!r} has the wrong type (allowed: {expected})"
    return loc, f"{error['msg']} (got {value!r})"


def scenario_from_dict(data: Any, source: str = "<dict>") -> Scenario:
    """Validate already-merged scenario data; raises :class:`ScenarioError` listing every problem."""
    if not isinstance(data, dict):
        raise ScenarioError([f"{source}: the file must be a mapping of sections (got {type(data).__name__})"])
    try:
        return Scenario.model_validate({**data, "source": source})
    except ValidationError as exc:
        raise ScenarioError(format_errors(exc, source, Scenario)) from None


def format_errors(exc: ValidationError, source: str, root: type[BaseModel]) -> list[str]:
    """One ``SOURCE: field.path: what is wrong (what is allowed)`` line per problem of ``exc``.

    ``root`` is the model that was validated (its fields list the allowed keys).
    """
    lines = []
    for error in exc.errors():
        loc, text = _describe(error, root)
        where = _format_loc(loc)
        lines.append(f"{source}: {where}: {text}" if where else f"{source}: {text}")
    return lines


def deep_merge(base: dict, override: dict) -> dict:
    """``override`` merged into a copy of ``base``: mappings recursively, everything else replaced."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _read_yaml(path: Path, shown: str) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError([f"{shown}: file not found"]) from None
    except IsADirectoryError:
        raise ScenarioError([f"{shown}: is a folder, not a scenario file"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"{shown}: cannot be read ({exc})"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ScenarioError([f"{shown}: YAML syntax error at {where}{problem}"]) from None
    if data is None:
        raise ScenarioError([f"{shown}: the file is empty (a scenario needs at least 'name' and 'road')"])
    if not isinstance(data, dict):
        raise ScenarioError([f"{shown}: the file must be a mapping of sections (got {type(data).__name__})"])
    return data


def _resolve(path: Path, shown: str, chain: tuple[Path, ...]) -> dict:
    data = _read_yaml(path, shown)
    parent_ref = data.pop("extends", None)
    if parent_ref is None:
        return data
    if not isinstance(parent_ref, str) or not parent_ref:
        raise ScenarioError(
            [f"{shown}: extends: {parent_ref!r} has the wrong type (allowed: a relative file path or a shipped name)"]
        )
    parent = (path.parent / parent_ref).resolve()
    shipped = SCENARIO_DIR / f"{parent_ref}.yaml"
    if not parent.is_file() and Path(parent_ref).name == parent_ref and shipped.is_file():
        parent = shipped.resolve()  # a bare name, e.g. curved-traffic: the shipped scenario (from any folder)
    if parent in chain or parent == path:
        cycle = " -> ".join(p.name for p in chain + (path, parent))
        raise ScenarioError([f"{shown}: extends: cycle {cycle} (allowed: a chain without repeats)"])
    if not parent.is_file():
        raise ScenarioError(
            [f"{shown}: extends: {parent_ref!r} not found (looked for {parent}; allowed: a file or a shipped name)"]
        )
    base = _resolve(parent, str(parent), chain + (path,))
    return deep_merge(base, data)


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario file, resolve its ``extends`` chain and validate it.

    A bare name such as ``curved-traffic`` is looked up among the shipped scenarios.
    Raises :class:`ScenarioError` with one ``FILE: field: problem (allowed)`` line per problem.
    """
    path = Path(path)
    if not path.exists() and path.suffix == "" and (SCENARIO_DIR / f"{path}.yaml").is_file():
        path = SCENARIO_DIR / f"{path}.yaml"
    shown = str(path)
    data = _resolve(path.resolve(), shown, ())
    return scenario_from_dict(data, source=shown)


def shipped_scenarios() -> dict[str, Scenario]:
    """The scenarios that ship with lkbench, by name (files starting with '_' are bases, not listed)."""
    found = {}
    for file in sorted(SCENARIO_DIR.glob("*.yaml")):
        if not file.name.startswith("_"):
            scenario = load_scenario(file)
            found[scenario.name] = scenario
    return found
