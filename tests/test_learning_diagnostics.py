"""What a run records about how its learner learns: checkpoint evaluations, diagnostics.csv, and the
learning settings (reward normalisation, KL limit, learning-rate schedule) that the methods share."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from lkbench import protocol
from lkbench.atomic import json_text
from lkbench.compare import compare
from lkbench.plan import plan_from_folder, plan_run
from lkbench.run_folder import RunFolder, RunInputError, normalizer_beside
from lkbench.runner import _Diagnostics, execute_run
from lkbench.tables import sample_efficiency_frame
from tests.test_runner import TINY

SMALL_PPO = ["n_steps=32", "batch_size=32", "n_epochs=2"]
CONSTANT_RATE = ["learning_rate_schedule=constant"]
"""A one-rollout run under the default linear schedule updates at rate 0 (its progress is already 1)."""


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def _run(tmp_path, name, method="ppo", steps=96, overrides=()):
    plan = plan_run(method, TINY, steps=steps, seed=5, device="cpu", eval_trials=1, overrides=[*SMALL_PPO, *overrides])
    execute_run(plan, tmp_path / name, show_progress=False)
    return tmp_path / name


def test_action_statistics_of_a_window_are_known_answers(tmp_path):
    diagnostics = _Diagnostics(tmp_path / "diagnostics.csv", max_steering_rad=0.8, window_steps=4)
    diagnostics.step(
        2, [{"steering_rad": 0.8, "target_speed_kmh": 0.0}, {"steering_rad": -0.8, "target_speed_kmh": 20.0}]
    )
    diagnostics.step(
        4, [{"steering_rad": 0.0, "target_speed_kmh": 30.0}, {"steering_rad": 0.4, "target_speed_kmh": 10.0}]
    )
    diagnostics.close()
    rows = pd.read_csv(tmp_path / "diagnostics.csv").set_index("name")["value"]
    assert rows["actions/steering_mean_rad"] == pytest.approx(0.1)
    # Deviations from the mean 0.1: 0.7, -0.9, -0.1, 0.3; squares 0.49 + 0.81 + 0.01 + 0.09 = 1.4, over 4: 0.35.
    assert rows["actions/steering_std_rad"] == pytest.approx(np.sqrt(0.35))
    assert rows["actions/steering_at_bound_fraction"] == pytest.approx(0.5)
    assert rows["actions/target_speed_mean_kmh"] == pytest.approx(15.0)
    assert rows["actions/target_speed_zero_fraction"] == pytest.approx(0.25)


def test_checkpoints_are_evaluated_once_each_and_listed(tmp_path, monkeypatch):
    out = _run(tmp_path, "run")
    diagnostics = pd.read_csv(out / "diagnostics.csv")
    assert {"train/approx_kl", "train/value_loss", "train/explained_variance", "actions/steering_std_rad"} <= set(
        diagnostics.name
    )
    assert diagnostics.timestep.is_monotonic_increasing
    results = protocol.evaluate_checkpoints(out, trials=2)
    # Checkpoints after the updates on rollouts 1 and 2, then the final model.
    assert [r["steps_trained"] for r in results] == [32, 64, 96]
    assert [r["checkpoint"] for r in results] == ["model_32_steps.zip", "model_64_steps.zip", "model.zip"]
    assert all(r["trials"] == 2 and r["episodes"] == 2 for r in results)
    assert (out / "checkpoints" / "eval-64.json").is_file() and (
        out / "checkpoints" / "eval_steps-96.parquet"
    ).is_file()
    # As JSON: a metric without data (no car ahead: the headways) is NaN here, null in the files.
    assert json_text(RunFolder(out).checkpoint_evaluations()) == json_text(results)
    assert any(value is None for value in RunFolder(out).checkpoint_evaluations()[0].values())

    def no_second_evaluation(*args, **kwargs):
        raise AssertionError("an evaluation already made was made again")

    # A checkpoint saved at the run's last step is superseded by the final model, not evaluated beside it.
    shutil.copyfile(out / "checkpoints" / "model_64_steps.zip", out / "checkpoints" / "model_96_steps.zip")
    assert [r["checkpoint"] for r in protocol.evaluate_checkpoints(out, trials=2)][-1] == "model.zip"
    monkeypatch.setattr(protocol, "evaluate", no_second_evaluation)
    assert json_text(protocol.evaluate_checkpoints(out, trials=2)) == json_text(results)
    with pytest.raises(RunInputError, match="evaluated with 2 trials, which --trials 3 would replace"):
        protocol.evaluate_checkpoints(out, trials=3)  # another trial count would replace them: refused
    with pytest.raises(AssertionError):
        protocol.evaluate_checkpoints(out, trials=3, replace=True)  # asked to: a new evaluation


def test_cli_eval_checkpoints(tmp_path):
    out = _run(tmp_path, "run", steps=64)
    cli = [sys.executable, "-m", "lkbench.cli", "eval", str(out), "--checkpoints"]
    done = subprocess.run([*cli, "--trials", "1", "--json"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert [r["steps_trained"] for r in json.loads(done.stdout)["checkpoints"]] == [32, 64]
    refused = subprocess.run([*cli, "--scenario", "night-rain"], capture_output=True, text=True)
    assert refused.returncode == 2 and refused.stderr.strip().endswith("(checkpoints are driven on the run's scenario)")
    pid = tmp_path / "pid"
    execute_run(plan_run("pid", TINY, seed=0, device="cpu", eval_trials=1), pid, show_progress=False)
    with pytest.raises(RunInputError, match="does not train"):
        protocol.evaluate_checkpoints(pid)


def test_standard_budget_evaluates_checkpoints_after_training():
    assert plan_run("ppo", TINY, budget="standard", seed=0, device="cpu").budget.checkpoint_trials == 20
    assert plan_run("ppo", TINY, budget="quick", seed=0, device="cpu").budget.checkpoint_trials == 0


def test_reward_normalisation_trains_on_scaled_rewards_and_logs_the_real_ones(tmp_path):
    plain = _run(tmp_path, "plain", steps=128, overrides=["n_steps=64", "normalize_reward=false"])
    scaled = _run(tmp_path, "scaled", steps=128, overrides=["n_steps=64", "normalize_reward=true"])
    # Before the first update both drive the same policy: the same first episode, logged in real rewards.
    first_plain, first_scaled = pd.read_csv(plain / "train.csv").iloc[0], pd.read_csv(scaled / "train.csv").iloc[0]
    assert first_plain["length"] < 64 and first_scaled["return"] == pytest.approx(first_plain["return"], abs=1e-9)
    assert (scaled / "checkpoints" / "model_64_steps_vecnormalize.pkl").is_file()
    assert not (plain / "checkpoints" / "model_64_steps_vecnormalize.pkl").exists()


def test_a_resumed_run_keeps_its_reward_statistics(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.agents import training_env

    out = _run(tmp_path, "run", steps=64, overrides=["normalize_reward=true"])
    plan = plan_from_folder(out)

    def vec_env():
        return make_vec_env(lambda: protocol.method_env(plan.method, plan.scenario), n_envs=1, seed=0)

    saved = normalizer_beside(RunFolder(out).checkpoint_path(32))
    resumed = training_env(vec_env(), plan.settings, saved)
    assert isinstance(resumed, VecNormalize)
    assert resumed.ret_rms.count == VecNormalize.load(str(saved), vec_env()).ret_rms.count > 1
    fresh = training_env(vec_env(), plan.settings, None)
    assert isinstance(fresh, VecNormalize) and fresh.ret_rms.count < 1
    assert training_env(vec_env(), plan.settings.model_copy(update={"normalize_reward": False})) is not fresh


@pytest.mark.parametrize("method", ["ppo", "vl-safe"])
def test_a_kl_limit_stops_an_update_early(method, tmp_path):
    limited = _run(
        tmp_path, "limited", method=method, steps=32, overrides=["n_epochs=5", "target_kl=1e-9", *CONSTANT_RATE]
    )
    free = _run(tmp_path, "free", method=method, steps=32, overrides=["n_epochs=5", *CONSTANT_RATE])
    from baselines.registry import METHODS

    updates = {
        name: METHODS[method].load_model(run / "model.zip")._n_updates for name, run in (("l", limited), ("f", free))
    }
    # The first minibatch's KL is ~0, every later one's over the limit: the update stops at the second
    # minibatch, in epoch 1 for ppo (its mirror twins make 2 minibatches per epoch), in epoch 2 for vl-safe.
    assert updates == {"l": {"ppo": 1, "vl-safe": 2}[method], "f": 5}


def test_a_linear_learning_rate_falls_to_zero(tmp_path):
    out = _run(tmp_path, "run", steps=128, overrides=["learning_rate_schedule=linear", "learning_rate=1e-3"])
    rates = pd.read_csv(out / "diagnostics.csv").query("name == 'train/learning_rate'").value.to_numpy()
    # Updates after rollouts 1-3 (the last one's log is not written by stable-baselines3): 1e-3 x (1 - k/4).
    assert rates == pytest.approx([7.5e-4, 5e-4, 2.5e-4])


def test_sample_efficiency_frame_is_the_mean_over_seeds_with_an_interval():
    records = pd.DataFrame(
        [
            {"method": "ppo", "seed": 0, "steps_trained": 100, "trials": 20, "rmse_m": 0.2, "departure_rate": 0.0},
            {"method": "ppo", "seed": 1, "steps_trained": 100, "trials": 20, "rmse_m": 0.4, "departure_rate": 0.5},
            {"method": "ddpg", "seed": 0, "steps_trained": 50, "trials": 20, "rmse_m": 0.3, "departure_rate": 0.1},
        ]
    ).assign(completion=[1.0, 0.5, 0.25])
    frame = sample_efficiency_frame(records).set_index("method")
    assert frame.loc["ppo", "rmse_m"] == pytest.approx(0.3) and frame.loc["ppo", "seeds"] == 2
    assert 0.2 <= frame.loc["ppo", "rmse_m_low"] < 0.3 < frame.loc["ppo", "rmse_m_high"] <= 0.4
    assert frame.loc["ddpg", "rmse_m_low"] == frame.loc["ddpg", "rmse_m_high"] == 0.3
    assert frame.loc["ppo", "completion"] == pytest.approx(0.75) and frame.loc["ddpg", "completion"] == 0.25


def test_compare_draws_the_sample_efficiency_figure_from_checkpoint_evaluations(tmp_path):
    runs = tmp_path / "runs"
    out = _run(runs, "ppo", steps=64)
    report = compare([runs], tmp_path / "cmp")
    summary = (tmp_path / "cmp" / "summary.md").read_text()
    assert "`sample_efficiency` not drawn: no checkpoint evaluations" in summary
    protocol.evaluate_checkpoints(out, trials=1)
    report = compare([runs], tmp_path / "cmp")
    assert tmp_path / "cmp" / "sample_efficiency_tiny.png" in report.written
    table = pd.read_csv(tmp_path / "cmp" / "sample_efficiency_tiny.csv")
    assert table.steps_trained.tolist() == [32, 64] and table.trials.tolist() == [1, 1]


def test_every_departure_from_the_paper_is_listed_with_its_reason():
    from baselines.fuse_ppo import PAPER_PPO_SETTINGS
    from baselines.registry import METHODS, PPOSettings

    departures, ppo_family = 0, 0
    for method in METHODS.values():
        if method.learner is None:
            continue
        defaults = method.resolve_settings({})
        paper = method.learner.original_settings()
        for departure in method.learner.departures:
            assert getattr(defaults, departure.setting) != departure.original and len(departure.reason) > 40
            departures += 1
        # Every other setting of the PPO family is the paper's table.
        if isinstance(defaults, PPOSettings):
            ppo_family += 1
            restored = defaults.model_copy(update=paper).model_dump()
            assert {k: restored[k] for k in PAPER_PPO_SETTINGS if k != "batch_size"} == {
                k: v for k, v in PAPER_PPO_SETTINGS.items() if k != "batch_size"
            }
            assert restored["batch_size"] == 64
    assert departures > 0 and ppo_family > 0  # the checks above ran
    done = subprocess.run([sys.executable, "-m", "lkbench.cli", "methods", "--verbose"], capture_output=True, text=True)
    assert done.returncode == 0
    assert "departs from the paper's table: learning_rate=0.0001 (was 0.0003)" in done.stdout
    assert "back to the paper's table: --set learning_rate=0.0003 --set batch_size=64" in done.stdout
    assert "departs from lkbench's first DDPG (the paper gives no DDPG settings): encoder=critic" in done.stdout
