"""The levels of a scenario family, and which of them training and testing may use.

A family (a scenario with a ``family`` section, :class:`~lkbench.scenario.Family`) is a distribution of
scenarios; level K is the one drawn from level seed K, a pure function of the family and K
(:func:`level_scenario`). Each varied field draws from a stream of its own, so that varying one more
field leaves what level K says of the others as it was.

The seeds are split once, for every family and method, as MetaDrive splits its maps:

- **test levels**: seeds ``0 .. TEST_LEVELS - 1``. Evaluation trial i on a family is test level i;
  no training ever draws one.
- **training levels**: seeds from :data:`TRAINING_LEVEL_BASE` on, minus any level whose conditions a
  ``family.hold_out`` combination names. ``--train-levels N`` trains on the first N of them; without it,
  on all of them (each reset draws one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lkbench.errors import InputError
from lkbench.scenario import Conditions, Family, ProceduralRoad, Scenario, scenario_from_dict

__all__ = [
    "TEST_LEVELS",
    "TRAINING_LEVEL_BASE",
    "MAX_LEVEL",
    "level_scenario",
    "level_conditions",
    "held_out",
    "TrainingLevels",
    "TrialLevels",
    "training_trial_levels",
    "check_level",
    "evaluation_name",
    "test_levels_label",
    "evaluated_on_label",
    "driven_on_label",
    "driven_on_note",
]

TEST_LEVELS = 100_000
"""Test levels are the seeds 0 .. TEST_LEVELS - 1 (evaluation trial i is test level i)."""
TRAINING_LEVEL_BASE = 100_000
"""Training levels are the seeds from here on (never a test level)."""
MAX_LEVEL = 2**31 - 1
"""The largest level seed."""
_SHORTEST_PIECE_M = 5.0
"""The last piece of a procedural road is cut to fit its length, but never shorter than this."""
_FIELDS = ("conditions", "road", "lanes", "traffic", "ego")
"""The family's streams: level K's field F draws from ``default_rng([K, index of F])``."""


def _stream(level: int, field: str) -> np.random.Generator:
    return np.random.default_rng([level, _FIELDS.index(field)])


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _whole(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    return int(rng.integers(bounds[0], bounds[1] + 1))


def check_level(level: int, flag: str = "--level") -> int:
    """``level`` if it is a level seed, else an :class:`InputError` naming ``flag``."""
    if not 0 <= level <= MAX_LEVEL:
        raise InputError(f"{flag}: {level} (allowed: 0..{MAX_LEVEL}; test levels 0..{TEST_LEVELS - 1})")
    return level


def level_conditions(family: Scenario, level: int) -> Conditions:
    """Level ``level``'s lighting, weather and marking wear (what a hold-out combination is judged on)."""
    varied, own = _family(family), family.conditions
    rng = _stream(level, "conditions")
    lighting = varied.lighting[int(rng.integers(len(varied.lighting)))] if varied.lighting else own.lighting
    weather = varied.weather[int(rng.integers(len(varied.weather)))] if varied.weather else own.weather
    wear = _uniform(rng, varied.marking_wear) if varied.marking_wear else own.marking_wear
    return Conditions(lighting=lighting, weather=weather, marking_wear=round(wear, 3))


def held_out(family: Scenario, level: int) -> bool:
    """Whether level ``level`` has a combination of conditions the family keeps out of training."""
    combinations = _family(family).hold_out
    if not combinations:
        return False
    conditions = level_conditions(family, level)
    return any(combination.holds(conditions) for combination in combinations)


def _family(scenario: Scenario) -> Family:
    if scenario.family is None:
        raise InputError(f"{scenario.source}: not a scenario family (allowed: a scenario with a family section)")
    return scenario.family


def _procedural_segments(road: ProceduralRoad, rng: np.random.Generator) -> list[dict]:
    """Straights and arcs until the drawn length; the last piece cut to fit, a sliver added to the one before."""
    target_m = _uniform(rng, road.length_m)
    segments: list[dict[str, dict[str, Any]]] = []
    total_m = heading_deg = 0.0
    while total_m < target_m - 1e-6:
        left_m = target_m - total_m
        if rng.random() < road.straight_share:
            piece: dict[str, dict[str, Any]] = {
                "straight": {"length_m": min(_uniform(rng, road.straight_length_m), left_m)}
            }
            total_m += piece["straight"]["length_m"]
        else:
            radius_m = _uniform(rng, road.arc_radius_m)
            angle_deg = min(_uniform(rng, road.arc_angle_deg), math.degrees(left_m / radius_m))
            direction = "left" if rng.random() < 0.5 else "right"
            turn = angle_deg if direction == "left" else -angle_deg
            if abs(heading_deg + turn) > road.max_heading_deg:  # turn the other way: the road never winds back
                direction, turn = ("right", -angle_deg) if direction == "left" else ("left", angle_deg)
            heading_deg += turn
            piece = {"arc": {"radius_m": radius_m, "angle_deg": angle_deg, "direction": direction}}
            total_m += radius_m * math.radians(angle_deg)
        sliver_m = target_m - total_m
        if 0 < sliver_m < _SHORTEST_PIECE_M:  # no piece of a few centimetres: this one takes the rest
            if "straight" in piece:
                piece["straight"]["length_m"] += sliver_m
            else:
                piece["arc"]["angle_deg"] += math.degrees(sliver_m / piece["arc"]["radius_m"])
            total_m = target_m
        segments.append(piece)
    return [_rounded(piece) for piece in segments]


def _rounded(piece: dict) -> dict:
    # Levels print as YAML a person reads: millimetres and hundredths of a degree are precise enough.
    kind, fields = next(iter(piece.items()))
    return {kind: {k: (round(v, 3) if isinstance(v, float) else v) for k, v in fields.items()}}


def level_scenario(family: Scenario, level: int) -> Scenario:
    """Level ``level`` of ``family``: the family's scenario with every varied field drawn from the level's
    seed, named ``NAME-level-K``, without the ``family`` section (so it drives as a plain scenario)."""
    varied = _family(family)
    check_level(level, "level")
    data = family.to_dict()
    data.pop("family")
    data["name"] = f"{family.name}-level-{level}"
    data["conditions"] = level_conditions(family, level).model_dump(mode="json")
    road, traffic, ego = dict(data["road"]), dict(data["traffic"]), dict(data["ego"])
    if varied.road is not None:
        road["segments"] = _procedural_segments(varied.road, _stream(level, "road"))
    rng = _stream(level, "lanes")
    if varied.lanes:
        road["lanes"] = _whole(rng, varied.lanes)
    if varied.lane_width_m:
        road["lane_width_m"] = round(_uniform(rng, varied.lane_width_m), 3)
    if varied.guardrails:
        road["guardrails"] = bool(varied.guardrails[int(rng.integers(len(varied.guardrails)))])
    rng = _stream(level, "traffic")
    if varied.vehicles:
        traffic["vehicles"] = _whole(rng, varied.vehicles)
    if varied.traffic_speed_kmh:
        traffic["speed_kmh"] = sorted(round(_uniform(rng, varied.traffic_speed_kmh), 2) for _ in range(2))
    if varied.behavior:
        traffic["behavior"] = varied.behavior[int(rng.integers(len(varied.behavior)))]
    rng = _stream(level, "ego")
    if varied.ego_speed_kmh:
        ego["speed_kmh"] = round(_uniform(rng, varied.ego_speed_kmh), 2)
    data.update(road=road, traffic=traffic, ego=ego)
    return scenario_from_dict(data, source=f"{family.source} (level {level})")


class TrainingLevels:
    """The levels training draws from: the first ``count`` training levels, or all of them (``count`` None).

    :param family: the scenario family.
    :param count: how many training levels (``--train-levels``); None: every training level.
    """

    def __init__(self, family: Scenario, count: int | None = None):
        _family(family)
        if count is not None and count < 1:
            raise InputError(f"--train-levels: {count} (allowed: >= 1, or leave it out for unlimited levels)")
        self.family, self.count = family, count
        self.seeds: tuple[int, ...] | None = None if count is None else _first_training_levels(family, count)
        """The training levels of a finite set, in order (held-out levels skipped); None when unlimited."""

    def draw(self, rng: np.random.Generator) -> int:
        """A training level for one episode, uniformly from the set."""
        if self.seeds is not None:
            return self.seeds[int(rng.integers(len(self.seeds)))]
        while True:
            level = int(rng.integers(TRAINING_LEVEL_BASE, MAX_LEVEL + 1))
            if not held_out(self.family, level):
                return level


def _first_training_levels(family: Scenario, count: int) -> tuple[int, ...]:
    seeds: list[int] = []
    level = TRAINING_LEVEL_BASE
    while len(seeds) < count:
        if level > TRAINING_LEVEL_BASE + 1000 * count:
            raise InputError(
                f"{family.source}: family.hold_out keeps nearly every level out of training (allowed: combinations "
                "that leave training levels)"
            )
        if not held_out(family, level):
            seeds.append(level)
        level += 1
    return tuple(seeds)


@dataclass(frozen=True)
class TrialLevels:
    """The levels an evaluation drives, one per trial: trial i (reset with seed ``seed_base + i``) is test
    level i, or, with ``training``, the i-th of those training levels (cycling through them).

    :param seed_base: the reset seed of trial 0 (the protocol's).
    :param training: training levels to drive instead of the test levels (:func:`training_trial_levels`).
    """

    seed_base: int
    training: tuple[int, ...] | None = None

    @property
    def split(self) -> str:
        return "test" if self.training is None else "training"

    def level_of(self, seed: int) -> int:
        trial = seed - self.seed_base
        if not 0 <= trial < TEST_LEVELS:
            raise InputError(f"trial seed {seed}: not a trial's (allowed: {self.seed_base}..+{TEST_LEVELS - 1})")
        return trial if self.training is None else self.training[trial % len(self.training)]


def training_trial_levels(family: Scenario, train_levels: int | None, trials: int) -> tuple[int, ...]:
    """The training levels an evaluation on a run's training levels drives: its ``train_levels`` levels, or
    (trained on every one) the first ``trials`` of them."""
    return TrainingLevels(family, train_levels if train_levels is not None else trials).seeds or ()


_TRAINING_LEVELS = " (training levels)"


def evaluation_name(scenario_name: str, split: str = "test") -> str:
    """The scenario an evaluation names: a family's test levels go by the family's name (as a plain scenario
    does), its training levels by ``NAME (training levels)``."""
    return scenario_name if split == "test" else scenario_name + _TRAINING_LEVELS


def test_levels_label(scenario_name: str) -> str:
    """How a family's test levels are shown where its name alone could be read as the family trained on."""
    return f"{scenario_name} (test levels)"


def evaluated_on_label(scenario_name: str, trained_on: str, evaluated_on: list[str]) -> str:
    """A column heading of compare's train-on / evaluated-on tables: the scenario the methods trained on is
    marked ``(trained on)``, or ``(test levels)`` where it is a family (its training levels are a column too)."""
    return driven_on_label(scenario_name, trained_on, _is_family(trained_on, evaluated_on))


def driven_on_label(scenario_name: str, trained_on: str, on_test_levels: bool) -> str:
    """A scenario driven on, as compare's tables name it: marked ``(trained on)`` where the methods trained on it,
    ``(test levels)`` where that was a family and the evaluation drove its test levels."""
    if scenario_name != trained_on:
        return scenario_name
    return test_levels_label(scenario_name) if on_test_levels else f"{scenario_name} (trained on)"


def _is_family(trained_on: str, evaluated_on: list[str]) -> bool:
    """Whether the scenario trained on is a family: its training levels are among the evaluations."""
    return evaluation_name(trained_on, "training") in evaluated_on


def driven_on_note(scenario_name: str, trained_on: str, evaluated_on: list[str]) -> str:
    """What an evaluation drove, said beside its name in the report's headings: the scenario trained on, a
    family's test levels or its training levels (where ``evaluated_on`` holds both), or another scenario."""
    if scenario_name == evaluation_name(trained_on, "training"):
        return "the levels trained on"
    if scenario_name != trained_on:
        return "another scenario"
    if _is_family(trained_on, evaluated_on):
        return "its test levels, which no training drew"
    return "the scenario trained on"
