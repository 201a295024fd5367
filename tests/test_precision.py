"""The numeric path: precision resolution, bf16 features close to fp32's, models that change precision."""

import json

import numpy as np
import pytest
import torch
import yaml
from gymnasium import spaces

from baselines.extractor import FusedExtractor
from baselines.precision import native_bf16, resolve_precision, set_precision
from baselines.registry import METHODS
from lkbench.compare import metrics_table
from lkbench.plan import plan_run
from lkbench.protocol import evaluate_run, load_policy
from lkbench.run_folder import RunInputError
from lkbench.runner import execute_run
from lkbench.scenario import load_scenario
from tests.test_runner import TINY

SPACE = spaces.Dict(
    {
        "image": spaces.Box(0, 255, (3, 32, 32), np.uint8),
        "lidar": spaces.Box(0.0, 1.0, (30,), np.float32),
        "pid": spaces.Box(-1.0, 1.0, (1,), np.float32),
        "semantic": spaces.Box(0, 99, (8,), np.int64),
    }
)
PPO_SMOKE = ["n_steps=32", "batch_size=32", "n_epochs=1"]


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def test_resolution():
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")
    with pytest.raises(ValueError, match=r"precision 'fp16' \(allowed: auto, fp32, bf16\)"):
        resolve_precision("fp16", "cpu")


def _batch(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    return {
        "image": torch.as_tensor(rng.random((n, 3, 32, 32)), dtype=torch.float32),
        "lidar": torch.as_tensor(rng.random((n, 30)), dtype=torch.float32),
        "pid": torch.as_tensor(rng.uniform(-1, 1, (n, 1)), dtype=torch.float32),
        "semantic": torch.as_tensor(rng.integers(0, 100, (n, 8)), dtype=torch.float32),
    }


def test_bf16_features_are_fp32_and_close_to_fp32_features_with_the_same_weights():
    torch.manual_seed(0)
    extractor = FusedExtractor(SPACE)
    batch = _batch(16)
    with torch.no_grad():
        exact = extractor(batch)
        extractor.set_precision("bf16")
        fast = extractor(batch)
        extractor.set_precision("fp32")
        again = extractor(batch)
    assert fast.dtype == torch.float32 and fast.shape == (16, 128)
    assert torch.equal(exact, again)  # fp32 after bf16 is fp32 as before: the weights were not touched
    scale = exact.abs().max().item()
    assert 0 < (fast - exact).abs().max().item() < 0.02 * scale  # bf16 keeps ~3 significant digits


def test_bf16_gradients_reach_every_weight_in_fp32():
    extractor = FusedExtractor(SPACE, precision="bf16")
    extractor(_batch(8)).square().mean().backward()
    for name, parameter in extractor.named_parameters():
        assert parameter.dtype == torch.float32 and parameter.grad is not None, name
        assert parameter.grad.dtype == torch.float32 and parameter.grad.abs().sum() > 0, name


def test_unknown_precision_is_refused_by_the_extractor_and_by_set():
    with pytest.raises(ValueError, match="precision 'half'"):
        FusedExtractor(SPACE, precision="half")  # type: ignore[arg-type]
    with pytest.raises(
        RunInputError, match=r"^--set precision: 'fp16' is not allowed \(allowed: 'auto', 'fp32' or 'bf16'\)$"
    ):
        plan_run("ppo", TINY, steps=64, seed=0, device="cpu", overrides=[*PPO_SMOKE, "precision=fp16"])


@pytest.mark.parametrize("name", ["ppo", "vl-safe", "ddpg"])
def test_every_learner_trains_in_bf16_and_records_the_resolved_precision(name, tmp_path):
    smoke = ["learning_starts=20"] if name == "ddpg" else PPO_SMOKE
    plan = plan_run(name, TINY, steps=64, seed=0, device="cpu", overrides=[*smoke, "precision=bf16"])
    execute_run(plan, tmp_path / name, show_progress=False)
    config = yaml.safe_load((tmp_path / name / "config.yaml").read_text())
    assert config["method_settings"]["precision"] == "bf16"
    assert json.loads((tmp_path / name / "eval.json").read_text())["precision"] == "bf16"
    model = load_policy(METHODS[name], tmp_path / name / "model.zip")
    policy = model.actor if name == "ddpg" else model.policy
    assert policy.features_extractor.precision == "bf16"


def test_auto_is_resolved_before_the_run_is_written():
    plan = plan_run("ppo", TINY, steps=64, seed=0, device="cpu", overrides=PPO_SMOKE)
    assert plan.settings.precision == resolve_precision("auto", "cpu") != "auto"


def test_a_bf16_model_evaluates_in_fp32_and_back(tmp_path):
    plan = plan_run("ppo", TINY, steps=64, seed=0, device="cpu", overrides=[*PPO_SMOKE, "precision=bf16"])
    trained = execute_run(plan, tmp_path / "run", show_progress=False)
    as_fp32 = evaluate_run(tmp_path / "run", trials=2, precision="fp32")
    assert as_fp32["precision"] == "fp32" and as_fp32["episodes"] == 2
    as_trained = evaluate_run(tmp_path / "run", trials=plan.eval_trials)
    assert as_trained["precision"] == "bf16" and as_trained["rmse_m"] == trained["rmse_m"]
    assert "ppo (seed 0, smoke, 64 steps, bf16) |" in metrics_table([tmp_path / "run"])
    model = load_policy(METHODS["ppo"], tmp_path / "run" / "model.zip")
    set_precision(model.policy, "fp32")
    assert model.policy.features_extractor.precision == "fp32"
    with pytest.raises(ValueError, match="holds no FusedExtractor"):
        set_precision(torch.nn.Linear(2, 2), "fp32")


@pytest.mark.expensive
def test_bf16_learns_what_fp32_learns(tmp_path):
    """ppo-pid at the quick budget, seeds 0 and 1, in both precisions (~15 min on 2 cores)."""
    rmse: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for precision, values in rmse.items():
        for seed in (0, 1):
            scenario = load_scenario("curved-traffic")
            plan = plan_run("ppo-pid", scenario, seed=seed, budget="quick", overrides=[f"precision={precision}"])
            result = execute_run(plan, tmp_path / f"{precision}-{seed}", show_progress=False)
            assert result["departure_rate"] <= 0.1, (precision, seed, result["departure_rate"])
            values.append(result["rmse_m"])
    # Measured (results/precision/): seed-to-seed spread 0.16-0.26 m in either precision.
    assert abs(np.mean(rmse["bf16"]) - np.mean(rmse["fp32"])) < 0.1, rmse
    assert max(rmse["bf16"]) < 0.4, rmse
