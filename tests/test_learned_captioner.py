"""The learned captioner: the slots of the template grammar, the shipped weights, training, and that it reads
only the frame."""

import itertools
import json

import numpy as np
import pytest
from tiny_blip import scene

from lkbench.captioner_training import (
    CaptionerTraining,
    LabelledFrames,
    _label_row,
    _mirror_labels,
    fit_slot_net,
    labelled_frames,
    slot_accuracy,
)
from lkbench.cli import main
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import load_scenario, scenario_from_dict
from lkbench.semantic import ModelUnavailableError, check_semantic, semantic_sensors, with_captioner
from lkbench.semantic.learned import LearnedCaptioner, NumpySlotNet, SlotNet, write_weights
from lkbench.semantic.learned_weights import CARD_FILE, SHIPPED_FOLDER, WEIGHTS_FILE
from lkbench.semantic.template import (
    CAPTION_SLOTS,
    TEMPLATE_VOCABULARY,
    TemplateCaptioner,
    caption_text,
    slot_phrases,
    template_slots,
)
from lkbench.sensors.scene import SceneObserver
from lkbench.sensors.suite import default_sensors


@pytest.fixture(scope="module")
def few_frames() -> LabelledFrames:
    """24 labelled frames of two short episodes (a few seconds to render)."""
    return labelled_frames(24, seed=7)


@pytest.fixture(scope="module")
def shipped() -> LearnedCaptioner:
    return LearnedCaptioner()


def test_slot_combinations_write_captions_of_listed_words_that_round_trip():
    # Every value of every slot, in 3,000 random combinations (all 96,768 take half a minute).
    rng = np.random.default_rng(0)
    combinations = [[values[int(rng.integers(len(values)))] for values in CAPTION_SLOTS.values()] for _ in range(3000)]
    assert all({row[i] for row in combinations} == set(v) for i, v in enumerate(CAPTION_SLOTS.values()))
    for values in combinations:
        caption = caption_text(slot_phrases(dict(zip(CAPTION_SLOTS, values))))
        ids = TEMPLATE_VOCABULARY.encode(caption, 32)
        assert TEMPLATE_VOCABULARY.UNKNOWN not in TEMPLATE_VOCABULARY.tokens(caption) and 1 not in ids
        assert len(TEMPLATE_VOCABULARY.tokens(caption)) <= 30
        assert TEMPLATE_VOCABULARY.decode(ids) == caption


def test_slots_of_a_scene_read_back_as_its_template_caption():
    facts = scene(lanes=3, ego_lane=1, curvature_ahead_1pm=-1 / 40, leader_gap_m=15.0, cars_right=1, lighting="night")
    assert template_slots(facts) == {
        "lanes": "three",
        "road": "curving sharply left",
        "ego_lane": "middle",
        "leader": "car close ahead",
        "traffic": "traffic on the right",
        "guardrails": "none",
        "lighting": "night",
        "weather": "clear",
        "wear": "none",
    }
    assert caption_text(slot_phrases(template_slots(facts))) == TemplateCaptioner().caption(np.zeros((4, 4, 3)), facts)
    assert template_slots(scene(lanes=1, ego_lane=0))["ego_lane"] == "none"


def test_mirrored_frames_get_the_mirrored_scenes_labels():
    scenes = [
        scene(lanes=lanes, ego_lane=lane, curvature_ahead_1pm=curvature, cars_left=left, cars_right=right)
        for lanes, lane, curvature, left, right in itertools.product(
            (1, 2, 3), (0, 1, 2), (-1 / 40, -1 / 100, 0.0, 1 / 300), (0, 1), (0, 2)
        )
        if lane < lanes
    ]
    labels = np.array([_label_row(s) for s in scenes])
    assert (_mirror_labels(labels) == np.array([_label_row(s.mirrored()) for s in scenes])).all()


def test_the_shipped_weights_load_and_caption_in_the_grammar(shipped, few_frames):
    assert shipped.folder == SHIPPED_FOLDER and shipped.card["view"] == "bev"
    assert (SHIPPED_FOLDER / WEIGHTS_FILE).stat().st_size < 2_000_000
    predicted = shipped.slots(few_frames.images)
    assert len(predicted) == len(few_frames.images) == 24
    for slots in predicted:
        assert all(slots[name] in values for name, values in CAPTION_SLOTS.items())
        # Only captions the template can write: no lane on one lane, no middle lane on two.
        assert (slots["ego_lane"] == "none") == (slots["lanes"] == "one")
        assert slots["ego_lane"] != "middle" or slots["lanes"] not in ("one", "two")
    caption = shipped.caption(few_frames.images[0])
    assert TEMPLATE_VOCABULARY.decode(TEMPLATE_VOCABULARY.encode(caption, 32)) == caption
    # Frames of any size are resized to the network's input: a 96 px frame captions too.
    assert shipped.caption(np.zeros((96, 96, 3), np.uint8)).endswith(".")


def test_the_shipped_weights_beat_chance_on_frames_they_never_saw(shipped, few_frames):
    accuracy = slot_accuracy(shipped.net, few_frames)["slot_accuracy"]
    assert accuracy["lighting"] >= 0.9 and accuracy["weather"] >= 0.9 and accuracy["lanes"] >= 0.9


def test_one_frame_through_numpy_gives_the_torch_networks_logits(few_frames):
    import torch

    net = SlotNet().eval()
    with torch.no_grad():
        for parameter in net.parameters():  # weights of a trained net's size, not the tiny initial ones
            parameter.normal_(0.0, 0.2)
        batch = net(torch.from_numpy(few_frames.images))
    single = NumpySlotNet({name: tensor.numpy() for name, tensor in net.state_dict().items()})
    assert len(few_frames.images) == 24
    for i, frame in enumerate(few_frames.images):
        every_slot = single.logits(frame)
        assert len(every_slot) == len(CAPTION_SLOTS)  # zip below would stop at the shorter
        for name, logits in zip(CAPTION_SLOTS, every_slot):
            expected = batch[name][i].numpy()
            assert np.allclose(logits, expected, rtol=1e-4, atol=1e-3 * np.abs(expected).max()), name


def test_a_few_epochs_on_a_few_frames_lower_the_loss(few_frames):
    net = SlotNet()
    losses = fit_slot_net(net, few_frames, CaptionerTraining(epochs=6, batch_size=8, learning_rate=2e-3))
    assert len(losses) == 6 and losses[-1] < 0.5 * losses[0]


def test_weights_written_and_read_back_are_the_same_network(tmp_path):
    net = SlotNet()
    card = {"captioner": "learned", "view": "bev", "slots": {k: list(v) for k, v in CAPTION_SLOTS.items()}}
    write_weights(tmp_path, net, card)
    loaded = LearnedCaptioner(tmp_path)
    assert loaded.card == card and sorted(p.name for p in tmp_path.iterdir()) == [CARD_FILE, WEIGHTS_FILE]
    written, read = net.state_dict(), loaded.net.state_dict()
    assert written.keys() == read.keys()
    for name, tensor in written.items():  # stored as float16: equal to its precision
        assert np.allclose(read[name].numpy(), tensor.numpy(), rtol=1e-3, atol=1e-4), name


class _Untouchable:
    def __getattr__(self, name):
        raise AssertionError(f"the learned captioner read SceneFacts.{name}")


def test_the_learned_captioner_never_reads_the_scene(shipped, few_frames, monkeypatch):
    assert shipped.caption(few_frames.images[0], _Untouchable())  # type: ignore[arg-type]
    assert shipped.key(few_frames.images[0], _Untouchable()) == shipped.key(few_frames.images[0].copy(), None)

    def no_facts(*args, **kwargs):
        raise AssertionError("the environment built SceneFacts for a captioner that reads only the frame")

    monkeypatch.setattr(SceneObserver, "facts", no_facts)
    sc = with_captioner(load_scenario("curved-traffic"), "learned")
    env = LaneKeepingEnv(sc, sensors=default_sensors(sc) + semantic_sensors(sc))
    env.reset(seed=0)
    captions = set()
    for _ in range(21):
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        captions.add(info["caption"])
        assert info["caption_mirror"].endswith(".")
    assert all(c.endswith(".") for c in captions)


def test_weights_of_another_view_or_no_weights_are_refused_in_one_line(tmp_path):
    front = load_scenario("paper-front")
    learned_front = with_captioner(front, "learned")
    with pytest.raises(ModelUnavailableError, match=r"trained on the 'bev' camera, not 'front'") as caught:
        check_semantic(learned_front)
    assert len(caught.value.problems) == 1 and "--view front" in caught.value.problems[0]
    empty = with_captioner(load_scenario("curved-clear"), "learned", model=str(tmp_path))
    with pytest.raises(ModelUnavailableError, match=r"semantic.model: .* no weights.pt and card.json there"):
        semantic_sensors(empty)
    (tmp_path / WEIGHTS_FILE).write_bytes(b"not torch")
    (tmp_path / CARD_FILE).write_text(json.dumps({"view": "bev", "slots": {"lanes": ["one"]}}))
    with pytest.raises(ModelUnavailableError, match="not this lkbench's template grammar"):
        check_semantic(empty)


def test_scenario_and_cli_accept_the_learned_captioner(capsys):
    data = {"name": "s", "road": {"segments": [{"straight": {"length_m": 300}}]}, "semantic": {"captioner": "learned"}}
    assert scenario_from_dict(data).semantic.captioner == "learned"
    assert main(["run", "--method", "blip-fuseppo", "--scenario", "paper-front", "--captioner", "learned"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trained on the 'bev' camera" in err[0]


def test_captioner_train_writes_weights_and_a_card_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "weights"
    assert main(["captioner", "train", "--out", str(out), "--frames", "12", "--epochs", "1"]) == 0
    card = json.loads((out / CARD_FILE).read_text())
    assert card["data"]["training_frames"] == 12 and card["data"]["training_frames_with_mirrors"] == 24
    assert card["training"]["epochs"] == 1 and set(card["validation"]["slot_accuracy"]) == set(CAPTION_SLOTS)
    assert LearnedCaptioner(out).caption(np.zeros((64, 64, 3), np.uint8)).endswith(".")
    assert "exact match" in capsys.readouterr().out
    # Weights already there are replaced only when asked.
    assert main(["captioner", "train", "--out", str(out), "--frames", "12", "--epochs", "1"]) == 2
    assert "already holds weights.pt, card.json" in capsys.readouterr().err
    # Rendered frames saved once are read back by a second training; other settings are refused.
    frames = tmp_path / "frames.npz"
    args = ["captioner", "train", "--out", str(out), "--replace", "--frames", "12", "--epochs", "1"]
    args += ["--frames-file", str(frames)]
    assert main(args) == 0 and frames.is_file()
    assert main(args) == 0 and "read 12 training and 1 validation frames" in capsys.readouterr().err
    assert main([*args[:-4], "--frames", "24", "--frames-file", str(frames)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--frames-file" in err[0] and "'frames': 12" in err[0]
    for bad, flag in ((["--frames", "0"], "--frames"), (["--learning-rate", "-1"], "--learning-rate")):
        assert main(["captioner", "train", "--out", str(out), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0]


def test_bench_captioner_reports_every_condition(tmp_path):
    from lkbench.bench import bench_captioner

    result = bench_captioner(frames_per_condition=6, calls=20)
    assert set(result["conditions"]) == {"day", "night", "rain", "fog", "worn"}
    for condition in result["conditions"].values():
        assert set(condition["slot_accuracy"]) == set(CAPTION_SLOTS) and 0 <= condition["exact_match"] <= 1
    assert result["ms_per_caption"] > 0


def test_compare_shows_a_run_with_another_captioner_caps_or_reward_as_its_own_row():
    from lkbench.aggregate import shown_method

    learned = {"scenario": {"semantic": {"captioner": "learned"}}}
    assert shown_method("blip-fuseppo", learned) == "blip-fuseppo (captioner learned)"
    assert shown_method("blip-fuseppo", {"scenario": {"semantic": {"captioner": "template"}}}) == "blip-fuseppo"
    assert shown_method("ppo-pid", learned) == "ppo-pid"  # it does not observe the captions
    caps = {"method_settings": {"caps_temporal": 0.1, "caps_spatial": 0.0, "caps_spatial_sigma": 0.05}, **learned}
    assert shown_method("blip-fuseppo", caps) == "blip-fuseppo (CAPS temporal 0.1) (captioner learned)"
    plain = {"method_settings": {"caps_temporal": 0.0, "caps_spatial": 0.0}, "scenario": {"reward": {"headway": None}}}
    assert shown_method("ddpg", plain) == "ddpg"
    headway = {"scenario": {"reward": {"headway": {"min_s": 1.5, "weight": 0.3}}}}
    assert shown_method("blip-fuseppo", headway) == "blip-fuseppo (headway reward 1.5 s)"
    assert shown_method("my-policy", learned) == "my-policy"  # an outside policy keeps its user's name
