"""Captioners: the template grammar on hand-built scenes, its closed vocabulary, BLIP from a folder, errors."""

import itertools
import math
import re

import numpy as np
import pytest
from tiny_blip import scene, tiny_blip_folder  # noqa: F401  (fixture)

from lkbench.scenario import ScenarioError, scenario_from_dict
from lkbench.semantic import ModelUnavailableError, build_captioner, with_captioner
from lkbench.semantic.blip import BlipCaptioner
from lkbench.semantic.frames import mirror_image
from lkbench.semantic.template import TEMPLATE_VOCABULARY, TemplateCaptioner
from lkbench.semantic.vocabulary import PAD_ID

TEMPLATE = TemplateCaptioner()
FRAME = np.zeros((96, 96, 3), np.uint8)
STRAIGHT = {"name": "s", "road": {"segments": [{"straight": {"length_m": 300}}]}}


def caption(facts):
    return TEMPLATE.caption(FRAME, facts)


def words(text):
    return set(re.findall(r"\w+", text))


def test_straight_empty_road():
    text = caption(scene())
    assert text == "straight two lane road, right lane, no car ahead, day, clear."
    assert not words(text) & {"curving", "close", "far", "traffic", "guardrails", "night", "rain", "worn"}


def test_sharp_left_curve_with_a_car_15_m_ahead():
    text = caption(scene(curvature_ahead_1pm=-1 / 40, leader_gap_m=15.0, leader_closing_mps=1.0))
    assert "curving sharply left" in text and "car close ahead" in text
    assert "right" not in text.replace("right lane", "")
    assert "curving gently right" in caption(scene(curvature_ahead_1pm=1 / 300))
    assert "curving moderately left" in caption(scene(curvature_ahead_1pm=-1 / 80))
    assert "car very close ahead" in caption(scene(leader_gap_m=4.0))
    assert "car far ahead" in caption(scene(leader_gap_m=40.0))


def test_night_rain_with_guardrails_and_worn_markings():
    text = caption(scene(lighting="night", weather="rain", guardrails=True, marking_wear=0.6, cars_left=2))
    assert {"night", "rain", "guardrails"} <= words(text)
    assert "badly worn markings" in text and "traffic on the left" in text
    assert "day" not in words(text) and "clear" not in words(text)
    assert "worn markings" in caption(scene(marking_wear=0.2)) and "worn" not in caption(scene(marking_wear=0.1))


def test_the_caption_never_states_the_offset():
    assert caption(scene(offset_m=-1.2)) == caption(scene(offset_m=0.7)) == caption(scene())


def _swap_sides(text):
    return re.sub(r"\b(left|right)\b", lambda m: {"left": "right", "right": "left"}[m.group(1)], text)


def test_mirrored_facts_swap_left_and_right_words():
    facts = scene(ego_lane=0, curvature_ahead_1pm=-1 / 40, cars_right=1, leader_gap_m=20.0)
    text, mirrored = caption(facts), caption(facts.mirrored())
    assert "curving sharply left" in text and "left lane" in text and "traffic on the right" in text
    assert mirrored == _swap_sides(text)
    assert facts.mirrored().mirrored() == facts
    middle = scene(lanes=3, ego_lane=1)
    assert caption(middle.mirrored()) == caption(middle)


ALL_SCENES = [
    scene(
        lanes=lanes,
        ego_lane=lane,
        curvature_ahead_1pm=curvature,
        leader_gap_m=gap,
        cars_left=left,
        cars_right=right,
        guardrails=rails,
        lighting=light,
        weather=weather,
        marking_wear=wear,
    )
    for lanes, lane, curvature, gap, left, right, rails, light, weather, wear in itertools.product(
        (1, 3, 6),
        (0, 1),
        (0.0, -1 / 30, 1 / 100, -1 / 400),
        (5.0, 20.0, 45.0, math.inf),
        (0, 1),
        (0, 2),
        (False, True),
        ("day", "dusk", "night"),
        ("clear", "rain", "fog"),
        (0.0, 0.3, 0.9),
    )
    if lane < lanes
]


def test_tokens_round_trip_within_the_closed_vocabulary():
    vocabulary = TEMPLATE_VOCABULARY
    longest = 0
    for facts in ALL_SCENES:
        text = caption(facts)
        ids = vocabulary.encode(text, 32)
        assert ids.dtype == np.int64 and ids.shape == (32,)
        assert ids.min() >= 0 and ids.max() < vocabulary.size
        assert 1 not in ids, f"word outside the vocabulary in {text!r}"
        assert vocabulary.decode(ids) == text
        longest = max(longest, int((ids != PAD_ID).sum()))
    assert longest <= 30  # the default length holds every caption
    assert vocabulary.decode(vocabulary.encode("straight two lane road, left lane.", 4)) == "straight two lane road"


def test_template_key_is_the_phrasing_so_equal_readings_share_it():
    a, b = scene(leader_gap_m=12.0, offset_m=0.3), scene(leader_gap_m=20.0, offset_m=-0.2)
    assert TEMPLATE.key(FRAME, a) == TEMPLATE.key(FRAME, b)
    assert TEMPLATE.key(FRAME, a) != TEMPLATE.key(FRAME, scene(leader_gap_m=5.0))


def test_blip_captions_from_a_local_folder_without_the_prompt(tiny_blip_folder):
    plain = BlipCaptioner(str(tiny_blip_folder), max_new_tokens=6)
    prompted = BlipCaptioner(str(tiny_blip_folder), prompt="a road seen from above", max_new_tokens=6)
    frame = np.random.default_rng(0).integers(0, 256, (96, 96, 3), dtype=np.uint8)
    assert plain.vocabulary.size == 30524  # BERT-uncased + [DEC] + [ENC]
    for captioner in (plain, prompted):
        text = captioner.caption(frame, scene())
        ids = captioner.vocabulary.encode(text, 32)
        assert 0 < (ids != PAD_ID).sum() <= 6  # greedy, short, nothing but the generated words
        assert ids.min() >= 0 and ids.max() < captioner.vocabulary.size
        assert captioner.caption(frame, scene()) == text  # greedy decoding is deterministic
    assert "road seen from above" not in prompted.caption(frame, scene())
    assert plain.key(frame, scene()) != plain.key(mirror_image(frame), scene())
    assert plain.key(frame, scene()) == plain.key(frame.copy(), scene(leader_gap_m=3.0))


def test_build_captioner_follows_the_scenario(tiny_blip_folder):
    sc = scenario_from_dict(
        {**STRAIGHT, "semantic": {"captioner": "blip", "model": str(tiny_blip_folder), "device": "cpu"}}
    )
    assert isinstance(build_captioner(sc.semantic), BlipCaptioner)
    assert isinstance(build_captioner(scenario_from_dict(STRAIGHT).semantic), TemplateCaptioner)


@pytest.mark.parametrize("model", ["lkbench-tests/no-such-blip", "/nonexistent/blip-folder"])
def test_missing_weights_fail_at_once_with_what_to_do(model):
    sc = scenario_from_dict({**STRAIGHT, "semantic": {"captioner": "blip", "model": model}}, source="x.yaml")
    with pytest.raises(ModelUnavailableError, match=r"x.yaml: semantic.model: .* not available offline") as caught:
        build_captioner(sc.semantic, sc.source)
    message = str(caught.value)
    assert "--local-dir" in message and "'template'" in message and "traceback" not in message.lower()
    assert isinstance(caught.value, ValueError)


def test_with_captioner_overrides_and_validates():
    sc = scenario_from_dict(STRAIGHT)
    blip = with_captioner(sc, "blip", model="/models/blip")
    assert blip.semantic.captioner == "blip" and blip.semantic.model == "/models/blip"
    assert sc.semantic.captioner == "template" and blip.road == sc.road
    with pytest.raises(ScenarioError, match=r"--captioner: 'blipp' is not allowed"):
        with_captioner(sc, "blipp")
