"""Safety scorers: the template is smooth and monotone in risk; BLIP ITM from a folder; the sensor's cadence."""

import math

import numpy as np
import pytest
import torch
from tiny_blip import scene, tiny_itm_folder  # noqa: F401  (fixture)

from lkbench.env import LaneKeepingEnv
from lkbench.scenario import scenario_from_dict
from lkbench.semantic import ModelUnavailableError, safety_sensor
from lkbench.semantic.safety import BlipItmSafety, TemplateSafety, safety_prompts, template_safety

STRAIGHT = {"name": "s", "road": {"segments": [{"straight": {"length_m": 300}}]}}


def p(offset_m=0.0, gap_m=math.inf, closing_mps=0.0, lidar_m=10.0, lane_width_m=4.0):
    return template_safety(offset_m, lane_width_m, gap_m, closing_mps, lidar_m)


def non_increasing(values):
    return bool(np.all(np.diff(values) <= 1e-12))


def test_template_score_is_monotone_in_every_risk():
    offsets = np.linspace(0.0, 3.0, 61)
    assert non_increasing([p(offset_m=d) for d in offsets])
    assert [p(offset_m=d) for d in offsets] == [p(offset_m=-d) for d in offsets]
    assert non_increasing([p(gap_m=20.0, closing_mps=v) for v in np.linspace(-2.0, 10.0, 61)])
    assert non_increasing([p(gap_m=g, closing_mps=3.0) for g in np.linspace(40.0, 0.5, 61)])
    assert non_increasing([p(lidar_m=m) for m in np.linspace(20.0, 0.1, 61)])
    assert p() == pytest.approx(1.0, abs=1e-4) and p(offset_m=1.0) == pytest.approx(0.5, abs=1e-3)
    assert p(gap_m=9.0, closing_mps=3.0) == pytest.approx(0.5, abs=1e-3)  # 3 s to collision
    assert p(lidar_m=1.5) == pytest.approx(0.5, abs=1e-3)
    assert 0.0 <= p(offset_m=5.0, gap_m=0.0, closing_mps=20.0, lidar_m=0.0) < 1e-6


def test_template_score_is_smooth():
    step = 1e-4
    for risk in (lambda x: p(offset_m=x), lambda x: p(gap_m=10.0, closing_mps=x), lambda x: p(lidar_m=2.0 + x)):
        left = (risk(0.0) - risk(-step)) / step
        right = (risk(step) - risk(0.0)) / step
        assert left == pytest.approx(right, abs=1e-3)  # no kink at the origin of any term


def test_template_scorer_reads_the_facts():
    scorer = TemplateSafety()
    calm, risky = scene(), scene(offset_m=1.2, leader_gap_m=6.0, leader_closing_mps=2.0, lidar_min_m=2.0)
    assert scorer.score(None, calm) > 0.99 > 0.2 > scorer.score(None, risky)
    assert scorer.key(None, calm) != scorer.key(None, risky)


def test_prompts_name_our_ego_colour():
    safe, unsafe = safety_prompts()
    assert safe == "red vehicle is driving safely with no car accidents."
    assert unsafe.startswith("The red car is deviating from its trajectory")


def test_blip_itm_is_the_softmax_over_the_two_match_scores(tiny_itm_folder):
    scorer = BlipItmSafety(str(tiny_itm_folder))
    frame = np.random.default_rng(1).integers(0, 256, (96, 96, 3), dtype=np.uint8)
    value = scorer.score(frame, scene())
    # The same number from the model's own forward (which encodes the image once per prompt).
    inputs = scorer._processor(images=[frame, frame], text=list(scorer.prompts), padding=True, return_tensors="pt")
    with torch.no_grad():
        logits = scorer._model(**inputs).itm_score
    match = logits[:, 1] - logits[:, 0]
    assert value == pytest.approx(float(torch.softmax(match, 0)[0]), abs=1e-5)
    assert 0.0 <= value <= 1.0


def test_safety_sensor_adds_safety_p_at_the_channel_cadence(tiny_itm_folder):
    sc = scenario_from_dict(
        {
            **STRAIGHT,
            "semantic": {"safety_scorer": "blip-itm", "safety_model": str(tiny_itm_folder), "every_k_steps": 3},
        }
    )
    sensor = safety_sensor(sc)
    env = LaneKeepingEnv(sc, sensors=[sensor])
    assert "safety" not in env.observation_space.spaces
    obs, info = env.reset(seed=0)
    start = sensor.counts.requests
    values = [info["safety_p"]]
    for _ in range(7):
        obs, _, _, _, info = env.step(np.array([0.0, 0.3], dtype=np.float32))
        values.append(info["safety_p"])
    assert sensor.counts.requests - start == 2  # steps 3 and 6 refresh, the rest reuse
    assert values[0] == values[1] == values[2] and values[3] == values[4] == values[5]
    assert all(0.0 <= v <= 1.0 for v in values) and set(obs) == set()


def test_missing_itm_weights_fail_with_what_to_do():
    sc = scenario_from_dict({**STRAIGHT, "semantic": {"safety_scorer": "blip-itm", "safety_model": "/no/such/itm"}})
    with pytest.raises(ModelUnavailableError, match=r"semantic.safety_model: .* offline .*'template' safety_scorer"):
        safety_sensor(sc)
