"""`lkbench eval --policy`: an outside policy under the protocol of the built-in methods, into a run folder
that show, compare and eval read like any other; the same policy gives the same metrics either way."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from lkbench.cli import main
from lkbench.metrics import METRIC_KEYS
from lkbench.plan import plan_run
from lkbench.protocol import EVAL_BATCH, method_env
from lkbench.run_folder import RunFolder
from lkbench.runner import execute_run
from lkbench.scenario import load_scenario, scenario_from_dict

TINY = """name: tiny
road:
  segments:
    - straight: {length_m: 60}
    - arc: {radius_m: 40, angle_deg: 60, direction: left}
traffic: {vehicles: 1}
episode: {duration_s: 6.0}
lidar: {beams: 30}
"""
EXAMPLES = Path(__file__).parents[1] / "examples"
PID = "baselines.classical:LaneKeepingAssistant"


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny scenario's file, a finished ppo run (smoke budget: 32 px camera) and a pid run, 3 trials each."""
    root = tmp_path_factory.mktemp("outside")
    (root / "tiny.yaml").write_text(TINY)
    scenario = load_scenario(root / "tiny.yaml")
    ppo = plan_run(
        "ppo",
        scenario,
        steps=64,
        seed=0,
        eval_trials=3,
        device="cpu",
        overrides=["n_steps=32", "batch_size=32", "n_epochs=1"],
    )
    execute_run(ppo, root / "ppo", show_progress=False)
    execute_run(plan_run("pid", scenario, seed=0, eval_trials=3), root / "pid", show_progress=False)
    return root


def _eval(capsys, *args) -> dict:
    assert main(["eval", *map(str, args), "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def _one_error_line(capsys, *needles) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert all(needle in lines[0] for needle in needles), lines[0]
    return lines[0]


def _same_drives(a: Path, b: Path, suffix: str = "") -> None:
    for log in ("eval_steps", "eval_episodes"):
        pd.testing.assert_frame_equal(
            pd.read_parquet(a / f"{log}{suffix}.parquet"), pd.read_parquet(b / f"{log}{suffix}.parquet")
        )


def test_a_runs_own_model_as_an_outside_policy_gives_the_runs_metrics(runs, tmp_path, capsys):
    again = _eval(capsys, runs / "ppo", "--trials", 3)
    out = tmp_path / "mine"
    model = runs / "ppo" / "model.zip"
    outside = _eval(
        capsys,
        "--policy",
        model,
        "--scenario",
        runs / "tiny.yaml",
        "--budget",
        "smoke",
        "--trials",
        3,
        "--name",
        "my-ppo",
        "--out",
        out,
    )
    assert {key: outside[key] for key in METRIC_KEYS} == {key: again[key] for key in METRIC_KEYS}
    assert outside["ci95"] == again["ci95"] and outside["eval_batch"] == EVAL_BATCH
    _same_drives(out, runs / "ppo")
    # The steps it says it trained (SB3's num_timesteps: the run's 64), not lkbench's budget.
    assert (outside["method"], outside["seed"], outside["budget"], outside["steps_trained"]) == (
        "my-ppo",
        0,
        "smoke",
        64,
    )
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["family"] == "outside" and config["observation"] == ["image", "lidar"]
    assert config["policy"]["spec"] == str(model) and config["policy"]["algo"] == "stable_baselines3:PPO"
    assert config["policy"]["sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert config["scenario"]["camera"]["width_px"] == 32 and config["evaluation"]["seed_base"] == 1_000_000
    assert (out / "model.zip").read_bytes() == model.read_bytes()
    assert RunFolder(out).state() == "complete" and (out / "train.csv").read_text().startswith("timestep,return")
    # Driven elsewhere with the sensing it was evaluated with, as a run is.
    elsewhere = _eval(capsys, out, "--scenario", "straight-clear", "--trials", 1)
    assert elsewhere["scenario"] == "straight-clear" and elsewhere["trained_on"] == "tiny"
    assert _eval(capsys, runs / "ppo", "--scenario", "straight-clear", "--trials", 1)["rmse_m"] == elsewhere["rmse_m"]
    _same_drives(out, runs / "ppo", "-straight-clear")


def test_the_classical_controller_as_a_factory_gives_pids_metrics(runs, tmp_path, capsys):
    pid = json.loads((runs / "pid" / "eval.json").read_text())
    for observation in ("none", "image,lidar,pid"):
        out = tmp_path / observation
        wrapped = _eval(
            capsys,
            "--policy",
            PID,
            "--observation",
            observation,
            "--scenario",
            runs / "tiny.yaml",
            "--budget",
            "smoke",  # the pid run's camera: its lane detector's estimates (logged) are the same too
            "--trials",
            3,
            "--out",
            out,
        )
        assert {key: wrapped[key] for key in METRIC_KEYS} == {key: pid[key] for key in METRIC_KEYS}
        _same_drives(out, runs / "pid")
        config = yaml.safe_load((out / "config.yaml").read_text())
        assert config["policy"]["drive"] == "controller" and config["observation"] == observation.split(",") * (
            observation != "none"
        )
        assert wrapped["method"] == "policy:classical.LaneKeepingAssistant" and not (out / "model.zip").exists()


def test_show_and_compare_read_an_outside_folder_beside_runs(runs, tmp_path, capsys):
    out = tmp_path / "runs" / "mine"
    _eval(
        capsys,
        "--policy",
        PID,
        "--scenario",
        runs / "tiny.yaml",
        "--budget",
        "smoke",
        "--trials",
        3,
        "--seed",
        4,
        "--name",
        "policy:pid",
        "--out",
        out,
    )
    assert main(["show", str(out), str(runs / "ppo")]) == 0
    assert "| policy:pid (seed 4, smoke, 0 steps) | ppo (seed 0, smoke, 64 steps" in capsys.readouterr().out
    assert (
        main(["compare", str(out), str(runs / "ppo"), str(runs / "pid"), "--out", str(tmp_path / "cmp"), "--json"]) == 0
    )
    report = json.loads(capsys.readouterr().out)
    groups = {g["method"]: g for g in report["groups"]}
    assert set(groups) == {"ppo", "pid", "policy:pid"} and report["left_out"] == []
    assert groups["policy:pid"]["seeds"] == [4] and groups["policy:pid"]["mean"] == groups["pid"]["mean"]
    summary = (tmp_path / "cmp" / "summary.md").read_text()
    assert "`policy:pid`: budget `smoke`, an outside policy" in summary
    assert main(["run", "--resume", str(out)]) == 2
    _one_error_line(capsys, "holds an outside policy's evaluation, which has nothing to resume")


def test_a_model_of_another_camera_is_refused_before_any_trial(runs, tmp_path, capsys):
    out = tmp_path / "mine"
    assert (
        main(
            [
                "eval",
                "--policy",
                str(runs / "ppo" / "model.zip"),
                "--scenario",
                str(runs / "tiny.yaml"),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_error_line(
        capsys,
        "its observation space Dict('image': Box(0, 255, (3, 32, 32), uint8)",
        "is not scenario tiny's Dict('image': Box(0, 255, (3, 96, 96), uint8)",
    )
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--policy", "nowhere/model.zip"], "lkbench eval: --policy: nowhere/model.zip: no such file (allowed: "),
        (
            ["--policy", "no_such_package.agents:make"],
            "--policy no_such_package.agents:make: no_such_package.agents does not import (ModuleNotFoundError",
        ),
        (["--policy", "json:no_such_factory"], "--policy json:no_such_factory: module json has no 'no_such_factory'"),
        (["--policy", PID, "--name", "ppo"], "--name: 'ppo' is a method of lkbench's"),
        (["--policy", PID, "--budget", "huge"], "--budget: 'huge' (allowed: smoke, quick, standard, paper)"),
        (["--policy", PID, "--set", "learning_rate=1"], "--set: learning_rate: an outside policy has no settings"),
        (["--policy", PID, "--checkpoints"], "--policy: not with --checkpoints"),
        (["--policy", PID, "--video-trial", "1"], "--video-trial: only with --video OUT.mp4"),
        (
            ["--policy", PID, "--trials", "2", "--video", "/tmp/lkbench-never-written.mp4", "--video-trial", "2"],
            "--video-trial: 2 (allowed: 0..1, a trial of this evaluation)",
        ),
        (["somewhere", "--name", "mine"], "--name: only with --policy SPEC"),
        (["somewhere", "--video-trial", "1"], "--video-trial: only with --policy SPEC"),
        ([], "a run folder DIR, or --policy SPEC, is required"),
    ],
)
def test_bad_outside_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "mine"
    assert main(["eval", *argv, "--out", str(out)] if argv and argv[0] == "--policy" else ["eval", *argv]) == 2
    _one_error_line(capsys, needle)
    assert not out.exists()


def test_vecnormalize_statistics_are_applied_as_in_training(runs, tmp_path, capsys, monkeypatch):
    ppo = runs / "ppo"
    config, method = RunFolder(ppo).read_config()
    env = DummyVecEnv([lambda: method_env(method, scenario_from_dict(config["scenario"]))])
    stats = VecNormalize(env, norm_obs_keys=["lidar"], norm_reward=False)
    stats.obs_rms["lidar"].mean[:] = 0.4
    stats.obs_rms["lidar"].var[:] = 0.01
    stats.save(tmp_path / "vecnormalize.pkl")
    # The same normalisation by hand, as a factory: (x - mean) / sqrt(var + eps), clipped at 10.
    (tmp_path / "by_hand.py").write_text(
        "import numpy as np\n"
        "from stable_baselines3 import PPO\n"
        "class Normalised:\n"
        "    def __init__(self):\n"
        f"        self.model = PPO.load({str(ppo / 'model.zip')!r}, device='cpu')\n"
        "        self.observation_space = self.model.observation_space\n"
        "    def predict(self, obs, deterministic=True):\n"
        "        lidar = np.clip((obs['lidar'] - 0.4) / np.sqrt(0.01 + 1e-8), -10, 10).astype(np.float32)\n"
        "        return self.model.predict({**obs, 'lidar': lidar}, deterministic=deterministic)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    common = ["--scenario", runs / "tiny.yaml", "--budget", "smoke", "--trials", 3]
    stats_out, hand_out = tmp_path / "stats", tmp_path / "hand"
    normalised = _eval(
        capsys,
        "--policy",
        ppo / "model.zip",
        "--vecnormalize",
        tmp_path / "vecnormalize.pkl",
        *common,
        "--out",
        stats_out,
    )
    _eval(capsys, "--policy", "by_hand:Normalised", *common, "--out", hand_out)
    _same_drives(stats_out, hand_out)
    assert not pd.read_parquet(stats_out / "eval_steps.parquet").equals(pd.read_parquet(ppo / "eval_steps.parquet"))
    assert (stats_out / "vecnormalize.pkl").read_bytes() == (tmp_path / "vecnormalize.pkl").read_bytes()
    # Driven again from the folder's own copies of the model and its statistics.
    assert _eval(capsys, stats_out, "--trials", 3)["rmse_m"] == normalised["rmse_m"]


def test_a_predict_policy_gets_batches_of_the_protocols_width(runs, tmp_path, capsys, monkeypatch):
    (tmp_path / "recording.py").write_text(
        "import numpy as np\n"
        "ROWS = []\n"
        "class Straight:\n"
        "    def predict(self, obs, deterministic=True):\n"
        "        ROWS.append({key: len(value) for key, value in obs.items()})\n"
        "        return np.zeros((len(obs['lidar']), 2), np.float32)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    result = _eval(
        capsys,
        "--policy",
        "recording:Straight",
        "--scenario",
        runs / "tiny.yaml",
        "--trials",
        3,
        "--out",
        tmp_path / "r",
    )
    import recording

    assert recording.ROWS and all(
        rows == {"image": EVAL_BATCH, "lidar": EVAL_BATCH, "pid": EVAL_BATCH} for rows in recording.ROWS
    )
    assert result["episodes"] == 3 and result["steering_std"] == 0.0


def test_a_policy_that_acts_wrongly_fails_its_folder_in_one_line(runs, tmp_path, capsys, monkeypatch):
    (tmp_path / "three_wheels.py").write_text("import numpy as np\ndef make():\n    return lambda obs: np.zeros(3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "r"
    assert (
        main(["eval", "--policy", "three_wheels:make", "--scenario", str(runs / "tiny.yaml"), "--out", str(out)]) == 2
    )
    _one_error_line(capsys, "--policy three_wheels:make: returned float64 of shape (3,) for an observation")
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "failed" and "shape (3,)" in status["error"]


def test_a_factory_whose_module_changed_is_not_driven_again(runs, tmp_path, capsys, monkeypatch):
    module = tmp_path / "steady.py"
    module.write_text("import numpy as np\ndef make():\n    return lambda obs: np.zeros(2, np.float32)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "r"
    _eval(capsys, "--policy", "steady:make", "--scenario", runs / "tiny.yaml", "--trials", 1, "--out", out)
    assert _eval(capsys, out, "--trials", 1)["trials"] == 1
    module.write_text(module.read_text() + "# tuned since\n")
    assert main(["eval", str(out), "--trials", "2"]) == 2
    _one_error_line(capsys, f"--policy steady:make: its module {module} changed since {out} was evaluated")


def test_the_plain_stable_baselines3_example_trains_and_is_evaluated(runs, tmp_path, capsys):
    trained = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "train_sb3_ppo.py"),
            *("--scenario", str(runs / "tiny.yaml"), "--budget", "quick", "--steps", "64", "--out", str(tmp_path)),
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])},
    )
    assert trained.returncode == 0, trained.stderr
    result = _eval(
        capsys,
        "--policy",
        tmp_path / "model.zip",
        *("--scenario", runs / "tiny.yaml", "--budget", "quick", "--trials", 2, "--name", "sb3-ppo"),
        *("--out", tmp_path / "eval"),
    )
    assert result["method"] == "sb3-ppo" and result["budget"] == "quick" and result["episodes"] == 2
