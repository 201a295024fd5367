"""`lkbench bench env --highway-env`: highway-env's own environment bare and under lkbench's sensor wrappers."""

import json

import pytest

from lkbench.cli import main


def test_bench_env_times_a_highway_env_environment_beside_its_wrapped_copies(capsys, monkeypatch):
    monkeypatch.setattr("lkbench.bench.BLOCK_STEPS", 5)  # racetrack's own observation takes ~0.1 s a step
    assert main(["bench", "env", "--highway-env", "racetrack-v0", "--seconds", "0.01", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["highway_env"] == "racetrack-v0" and result["sensors"] == "image, lidar, pid"
    assert result["lane_pieces"] == 18 and result["kerb_segments"] > 0
    for side in ("bare", "wrapped", "captioned"):
        assert result[f"{side}_step_ms"] > 0
    assert result["wrapped_over_bare_time"] == pytest.approx(result["wrapped_step_ms"] / result["bare_step_ms"])
    assert result["extra_over_bare_time"] == pytest.approx(result["wrapped_over_bare_time"] - 1.0)
