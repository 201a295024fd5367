"""The semantic channel inside the environment with BLIP from a folder, the command line, the bench."""

import numpy as np
import pytest
import yaml
from tiny_blip import tiny_blip_folder, tiny_itm_folder  # noqa: F401  (fixtures)

from lkbench.bench import bench_semantic
from lkbench.cli import main
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import load_scenario, scenario_from_dict
from lkbench.semantic import ModelUnavailableError, check_semantic, safety_sensor, semantic_sensors
from lkbench.semantic.frames import mirror_image
from lkbench.sensors.suite import default_sensors

SHORT = {
    "name": "short",
    "road": {"segments": [{"straight": {"length_m": 200}}]},
    "traffic": {"vehicles": 2},
    "episode": {"duration_s": 3.0},
}


def blip_scenario(caption_folder, itm_folder, **semantic):
    return scenario_from_dict(
        {
            **SHORT,
            "semantic": {
                "captioner": "blip",
                "model": str(caption_folder),
                "max_new_tokens": 5,
                "every_k_steps": 5,
                "device": "cpu",
                "safety_scorer": "blip-itm",
                "safety_model": str(itm_folder),
                **semantic,
            },
        }
    )


def test_a_whole_episode_with_blip_stays_inside_the_declared_space(tiny_blip_folder, tiny_itm_folder):
    sc = blip_scenario(tiny_blip_folder, tiny_itm_folder)
    semantic = semantic_sensors(sc)
    env = LaneKeepingEnv(sc, sensors=default_sensors(sc) + semantic + [safety_sensor(sc)])
    space = env.observation_space["semantic"]
    assert space.dtype == np.int64 and space.shape == (32,) and space.low.min() == 0 and space.high.max() == 30523
    obs, info = env.reset(seed=0)
    steps, done = 0, False
    while not done:
        for key in ("semantic", "semantic_mirror"):
            assert obs[key].dtype == np.int64 and space.contains(obs[key]), key
        assert isinstance(info["caption"], str) and 0.0 <= info["safety_p"] <= 1.0
        obs, _, terminated, truncated, info = env.step(np.array([0.0, 0.3], dtype=np.float32))
        steps, done = steps + 1, terminated or truncated
    assert steps == 30 and [s for s, _ in semantic[0].captions] == [0, 5, 10, 15, 20, 25, 30]
    # The mirror went through the same captioner path, on the mirrored frame.
    captioner = semantic[1].captioner
    assert info["caption_mirror"] == captioner.caption(mirror_image(env.measurements.image), env.measurements.scene)


def test_blip_caches_by_frame_content(tiny_blip_folder, tiny_itm_folder):
    # A car standing still on an empty road by day sees the same frame every step.
    data = blip_scenario(tiny_blip_folder, tiny_itm_folder, every_k_steps=1, mirror=False).to_dict()
    sc = scenario_from_dict({**data, "traffic": {"vehicles": 0}, "ego": {"speed_kmh": 0.0}})
    (sensor,) = semantic_sensors(sc)
    env = LaneKeepingEnv(sc, sensors=[sensor])
    env.reset(seed=0)
    misses, hits = sensor.counts.misses, sensor.counts.hits
    for _ in range(4):
        env.step(np.array([0.0, -1.0], dtype=np.float32))
    assert sensor.counts.misses == misses and sensor.counts.hits == hits + 4


def write_scenario(tmp_path, semantic):
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump({**SHORT, "semantic": semantic}), encoding="utf-8")
    return path


def test_missing_weights_on_the_command_line_exit_2_with_the_message(tmp_path, capsys):
    path = write_scenario(tmp_path, {"captioner": "blip", "model": str(tmp_path / "no-blip-here")})
    assert main(["bench", "semantic", "--scenario", str(path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert f"{path}: semantic.model: " in err and "not available offline" in err and "'template' captioner" in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.yaml"]


def test_check_semantic_fails_early_without_loading(tmp_path, tiny_blip_folder, tiny_itm_folder):
    sc = blip_scenario(tiny_blip_folder, tiny_itm_folder)
    check_semantic(sc, captions=True, safety=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text("{}")
    broken = scenario_from_dict({**sc.to_dict(), "semantic": {**sc.semantic.model_dump(), "safety_model": str(empty)}})
    check_semantic(broken, captions=True, safety=False)  # the safety model is not asked for
    with pytest.raises(
        ModelUnavailableError, match="semantic.safety_model: .* the folder holds no complete checkpoint"
    ):
        check_semantic(broken, captions=False, safety=True)
    check_semantic(load_scenario("curved-traffic"), captions=True, safety=True)  # template: nothing to check


def test_bench_semantic_reports_its_figures():
    result = bench_semantic(load_scenario("curved-traffic"), seconds=0.5, steps=60)
    keys = {
        "template_ms_per_caption",
        "blip_tiny_ms_per_caption",
        "captions_per_1000_steps",
        "cache_hit_rate",
        "semantic_share_of_step",
    }
    assert keys <= set(result) and all(result[k] >= 0 for k in keys)
    # 60 steps at K = 10 from one reset: steps 0, 10, ..., 60 refresh (7), i.e. about 1000 / K + resets.
    assert result["captions_per_1000_steps"] == pytest.approx(1000 * 7 / 60)
    assert 0 < result["semantic_share_of_step"] < 1 and 0 <= result["cache_hit_rate"] <= 1
