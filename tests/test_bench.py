"""`lkbench bench env --highway-env`: highway-env's own environment bare and under lkbench's sensor wrappers;
`lkbench bench determinism`: whether fp32 updates repeat, here and under lesser kernels; `lkbench bench caps`: training
with the CAPS terms on beside off."""

import json

import pytest

from baselines.precision import kernel_isa
from lkbench.bench import BENCH_CAPS, KERNEL_CAPS, bench_caps, bench_determinism
from lkbench.cli import main
from lkbench.scenario import load_scenario


def test_bench_env_times_a_highway_env_environment_beside_its_wrapped_copies(capsys, monkeypatch):
    monkeypatch.setattr("lkbench.bench.harness.BLOCK_STEPS", 5)  # racetrack's own observation takes ~0.1 s a step
    assert main(["bench", "env", "--highway-env", "racetrack-v0", "--seconds", "0.01", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["highway_env"] == "racetrack-v0" and result["sensors"] == "image, lidar, pid"
    assert result["lane_pieces"] == 18 and result["kerb_segments"] > 0
    for side in ("bare", "wrapped", "captioned"):
        assert result[f"{side}_step_ms"] > 0
    assert result["wrapped_over_bare_time"] == pytest.approx(result["wrapped_step_ms"] / result["bare_step_ms"])
    assert result["extra_over_bare_time"] == pytest.approx(result["wrapped_over_bare_time"] - 1.0)


def test_bench_determinism_repeats_here_and_caps_the_kernels_of_each_lesser_instruction_set():
    result = bench_determinism(load_scenario("curved-traffic"), "ppo", "smoke", steps=2)
    assert result["kernels"] == kernel_isa() and result["repeats_bit_for_bit"] is True
    assert len(result["fingerprint"]) == 16 and result["max_abs_weight_change_last"] > 0
    names = [name for name, _, _, _ in KERNEL_CAPS]
    lesser = KERNEL_CAPS[names.index(kernel_isa()) + 1 :]
    for name, kind, _, _ in lesser:  # each side's process ran under its cap
        assert result[f"as_{kind}_kernels"] == name and result[f"as_{kind}_diff_last"] >= 0
    assert sum("fingerprint" in key for key in result) == 1 + len(lesser)


@pytest.mark.parametrize("method", ["ppo", "ddpg"])
def test_bench_caps_trains_with_the_terms_on_beside_off(method):
    result = bench_caps(load_scenario("curved-traffic"), method, "smoke", repeats=1)
    assert (result["caps_temporal"], result["caps_spatial"]) == tuple(BENCH_CAPS.values()) == (0.1, 0.1)
    assert result["off_steps_per_s"] > 0 and result["on_steps_per_s"] > 0
    assert result["on_over_off"] == pytest.approx(result["off_steps_per_s"] / result["on_steps_per_s"])
    # The "on" side computed both terms: its last update logged their mean distances between actions.
    assert result["caps_temporal_loss"] > 0 and result["caps_spatial_loss"] > 0
