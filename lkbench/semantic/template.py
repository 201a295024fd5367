"""The template grammar and the ``template`` captioner.

The grammar (:data:`CAPTION_SLOTS`) is a caption as one value per slot (lane count, road shape, the
ego's lane, the leader, traffic beside, guardrails, lighting, weather, wear), written out in a fixed
order (:func:`slot_phrases`, :func:`caption_text`) in a closed vocabulary (:data:`TEMPLATE_VOCABULARY`).
The ``template`` captioner (the offline default) is an idealised VLM: it reads the slots off the
simulator's ground truth (:class:`~lkbench.sensors.scene.SceneFacts`, :func:`template_slots`). It never
states the ego's offset in its lane (the PID channel's job). Two scenes that read the same share a
cache key (the phrase choices).
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from lkbench.semantic.vocabulary import ClosedVocabulary, Vocabulary
from lkbench.sensors.scene import SceneFacts

__all__ = [
    "MAX_CAPTIONED_LANES",
    "TemplateCaptioner",
    "template_phrases",
    "template_slots",
    "slot_phrases",
    "caption_text",
    "CAPTION_SLOTS",
    "TEMPLATE_VOCABULARY",
    "STRAIGHT_BELOW_1PM",
    "CURVE_GRADES",
    "LEADER_NEARNESS",
    "MARKING_WEAR_WORDS",
]

STRAIGHT_BELOW_1PM = 1.0 / 500.0
"""A road whose curvature ahead is below this (radius above 500 m) reads as straight."""
CURVE_GRADES: tuple[tuple[float, str], ...] = ((1.0 / 60.0, "sharply"), (1.0 / 150.0, "moderately"), (0.0, "gently"))
"""(curvature from which it applies [1/m], word): radius under 60 m sharply, under 150 m moderately."""
LEADER_NEARNESS: tuple[tuple[float, str], ...] = ((10.0, "very close"), (25.0, "close"), (50.0, "far"))
"""(bumper gap under which it applies [m], word); no leader within 50 m reads 'no car ahead'."""
MARKING_WEAR_WORDS: tuple[tuple[float, str], ...] = ((0.5, "badly worn markings"), (0.15, "worn markings"))
"""(paint fraction missing from which it applies, phrase); less wear is not mentioned."""
_COUNTS = ("one", "two", "three", "four", "five", "six")
MAX_CAPTIONED_LANES = len(_COUNTS)
"""The most parallel lanes the template grammar names (its vocabulary, and the learned captioner's, is fixed)."""
_LIGHTING = ("day", "dusk", "night")
_WEATHER = ("clear", "rain", "fog")
_SIDES = ("left", "right")
_LANE_POSITIONS = ("left", "middle", "right")
_TRAFFIC = ("traffic on the left", "traffic on the right", "traffic on both sides")


CAPTION_SLOTS: dict[str, tuple[str, ...]] = {
    "lanes": _COUNTS,
    "road": (
        "straight",
        *(f"curving {grade} {side}" for _, grade in reversed(CURVE_GRADES) for side in _SIDES),
    ),
    "ego_lane": ("none", *_LANE_POSITIONS),
    "leader": (*(f"car {word} ahead" for _, word in LEADER_NEARNESS), "no car ahead"),
    "traffic": ("none", *_TRAFFIC),
    "guardrails": ("none", "guardrails"),
    "lighting": _LIGHTING,
    "weather": _WEATHER,
    "wear": ("none", *(words for _, words in reversed(MARKING_WEAR_WORDS))),
}
"""The template grammar as slots, each with its closed list of values (``none``: the phrase is left out).

A caption is one value per slot (:func:`template_slots`) written out by :func:`slot_phrases`; the
``learned`` captioner predicts the values from the frame, the ``template`` one reads them off the facts.
"""


def template_slots(scene: SceneFacts) -> dict[str, str]:
    """The value of every slot of :data:`CAPTION_SLOTS` that the scene's facts state."""
    curvature = scene.curvature_ahead_1pm
    if abs(curvature) < STRAIGHT_BELOW_1PM:
        road = "straight"
    else:
        grade = next(word for limit, word in CURVE_GRADES if abs(curvature) >= limit)
        road = f"curving {grade} {_SIDES[curvature > 0]}"
    position = 0 if scene.ego_lane == 0 else 2 if scene.ego_lane == scene.lanes - 1 else 1
    nearness = next((word for limit, word in LEADER_NEARNESS if scene.leader_gap_m < limit), None)
    leader = f"car {nearness} ahead" if nearness else "no car ahead"
    traffic = "none"
    if scene.cars_left or scene.cars_right:
        traffic = _TRAFFIC[2 if scene.cars_left and scene.cars_right else 1 if scene.cars_right else 0]
    return {
        "lanes": _COUNTS[scene.lanes - 1],
        "road": road,
        "ego_lane": _LANE_POSITIONS[position] if scene.lanes > 1 else "none",
        "leader": leader,
        "traffic": traffic,
        "guardrails": "guardrails" if scene.guardrails else "none",
        "lighting": scene.lighting,
        "weather": scene.weather,
        "wear": next((words for limit, words in MARKING_WEAR_WORDS if scene.marking_wear >= limit), "none"),
    }


def slot_phrases(slots: dict[str, str]) -> tuple[str, ...]:
    """The caption's phrases, in order, from one value per slot (``none`` values are left out)."""
    road = slots["road"]
    phrases = [f"straight {slots['lanes']} lane road" if road == "straight" else f"{slots['lanes']} lane road {road}"]
    if slots["ego_lane"] != "none":
        phrases.append(f"{slots['ego_lane']} lane")
    phrases.append(slots["leader"])
    phrases += [slots[name] for name in ("traffic", "guardrails") if slots[name] != "none"]
    phrases += [slots["lighting"], slots["weather"]]
    if slots["wear"] != "none":
        phrases.append(slots["wear"])
    return tuple(phrases)


def template_phrases(scene: SceneFacts) -> tuple[str, ...]:
    """The template caption's phrases, in order; the caption is them joined by ', ' plus '.'."""
    return slot_phrases(template_slots(scene))


def caption_text(phrases: tuple[str, ...]) -> str:
    """A caption from its phrases: joined by ', ' and ended with '.'."""
    return ", ".join(phrases) + "."


def _grammar_words() -> set[str]:
    """Every word and mark the template can write (the closed vocabulary)."""
    text = " ".join(
        [
            *_COUNTS,
            *_LIGHTING,
            *_WEATHER,
            *_SIDES,
            *_LANE_POSITIONS,
            *_TRAFFIC,
            *(word for _, word in CURVE_GRADES + LEADER_NEARNESS + MARKING_WEAR_WORDS),
            "straight lane road curving no car ahead guardrails , .",
        ]
    )
    return set(text.split())


TEMPLATE_VOCABULARY = ClosedVocabulary(_grammar_words())
"""The template's closed vocabulary (shipped in lkbench: no download, no optional package)."""


class TemplateCaptioner:
    """The offline captioner: ground truth in a fixed grammar, e.g.

    ``two lane road curving sharply left, left lane, car close ahead, guardrails, night, rain.``

    Road: lane count, straight (curvature ahead under :data:`STRAIGHT_BELOW_1PM`) or curving
    left/right gently, moderately or sharply (:data:`CURVE_GRADES`, on the mean curvature over the
    next 30 m); the ego's lane (left, middle, right); the leader in its lane (:data:`LEADER_NEARNESS`);
    traffic in the other lanes around it; guardrails; lighting; weather; worn markings
    (:data:`MARKING_WEAR_WORDS`). At most 30 tokens, so the default 32 ids hold every caption.
    """

    name = "template"
    vocabulary: Vocabulary = TEMPLATE_VOCABULARY
    reads_scene = True

    def key(self, image: np.ndarray, scene: SceneFacts | None) -> Hashable:
        return template_phrases(_facts(scene))

    def caption(self, image: np.ndarray, scene: SceneFacts | None) -> str:
        return caption_text(template_phrases(_facts(scene)))


def _facts(scene: SceneFacts | None) -> SceneFacts:
    if scene is None:
        raise ValueError("the template captioner writes from the scene's facts: scene is None")
    return scene
