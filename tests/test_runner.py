"""`lkbench run`: every method trains briefly, writes the contract's run folder, reloads and predicts the same."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from baselines.agents import BatchedPolicy
from baselines.registry import METHODS
from lkbench.cli import main
from lkbench.plan import plan_from_folder, plan_run
from lkbench.protocol import EVAL_BATCH, EVAL_SEED_BASE, load_policy, method_env
from lkbench.run_folder import TRAIN_LOG_COLUMNS, RunFolder, RunInputError
from lkbench.runner import _TrainLog, execute_run, resume_point
from lkbench.scenario import scenario_from_dict
from lkbench.termination import EndReason

TINY = scenario_from_dict(
    {
        "name": "tiny",
        "road": {
            "segments": [
                {"straight": {"length_m": 60}},
                {"arc": {"radius_m": 40, "angle_deg": 60, "direction": "left"}},
            ]
        },
        "traffic": {"vehicles": 1},
        "episode": {"duration_s": 6.0},
        "lidar": {"beams": 30},
    }
)
RUN_FILES = {
    "config.yaml",
    "model.zip",
    "train.csv",
    "tb",
    "eval.json",
    "eval_steps.parquet",
    "eval_episodes.parquet",
    "status.json",
}
METRICS = {
    "episodes",
    "steps",
    "rmse_m",
    "std_m",
    "nrmse",
    "mean_abs_offset_m",
    "max_abs_offset_m",
    "departure_rate",
    "collision_rate",
    "failure_rate",
    "mean_speed_kmh",
    "speed_rmse_kmh",
    "steering_std",
    "completion",
    "steering_rate_rms_radps",
    "steering_smoothness_rad",
    "lateral_jerk_rms_mps3",
    "headway_min_s",
    "headway_under_1s_share",
    "ttc_min_s",
}


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_runs_and_writes_the_run_folder(name, tmp_path):
    family = METHODS[name].family
    overrides = {"ppo": ["n_steps=32", "batch_size=32", "n_epochs=2"], "ddpg": ["learning_starts=50"]}
    overrides["vl-safe"] = overrides["ppo"]
    plan = plan_run(name, TINY, steps=160, seed=3, device="cpu", overrides=overrides.get(family, []))
    out = tmp_path / name
    result = execute_run(plan, out, show_progress=False)
    files = {p.name for p in out.iterdir()}
    expected = RUN_FILES if METHODS[name].trains else RUN_FILES - {"model.zip", "tb"}
    assert expected <= files
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    stored = json.loads((out / "eval.json").read_text())
    assert METRICS <= set(stored) and set(stored["ci95"]) <= METRICS
    assert stored["episodes"] == plan.eval_trials == 2
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["seed"] == 3 and config["method"] == name and config["scenario"]["name"] == "tiny"
    assert "torch" in config["versions"]
    steps = pd.read_parquet(out / "eval_steps.parquet")
    assert {"trial", "t", "offset_m", "speed_kmh", "steering", "reward", "lidar_min_m", "caption"} <= set(steps.columns)
    if METHODS[name].trains:
        train = pd.read_csv(out / "train.csv")
        assert list(train.columns) == list(TRAIN_LOG_COLUMNS)
        assert set(train.end_reason) <= {str(reason) for reason in EndReason}
        # The lane term is 1 at the lane centre and falls off it; no headway term in this scenario's reward.
        assert (train.mean_lane_term <= 1).all() and train.mean_headway_term.isna().all()
        model = load_policy(METHODS[name], out / "model.zip")
        extractor = model.actor.features_extractor if name == "ddpg" else model.policy.features_extractor
        assert extractor.branches == METHODS[name].observation and extractor.features_dim == 128
        env = method_env(METHODS[name], plan.scenario)
        obs, _ = env.reset(seed=EVAL_SEED_BASE)
        batch = {key: np.stack([value] * EVAL_BATCH) for key, value in obs.items()}
        first = BatchedPolicy(model, EVAL_BATCH)(batch)[0]
        again = BatchedPolicy(load_policy(METHODS[name], out / "model.zip"), EVAL_BATCH)(batch)[0]
        assert np.array_equal(first, again) and env.action_space.contains(first.astype(np.float32))
    assert result["rmse_m"] == stored["rmse_m"]


def test_same_seed_same_first_actions(tmp_path):
    actions = []
    for k in range(2):
        plan = plan_run(
            "ppo", TINY, steps=64, seed=11, device="cpu", overrides=["n_steps=32", "batch_size=32", "n_epochs=1"]
        )
        execute_run(plan, tmp_path / f"r{k}", show_progress=False)
        model = load_policy(METHODS["ppo"], tmp_path / f"r{k}" / "model.zip")
        env = method_env(METHODS["ppo"], plan.scenario)
        obs, _ = env.reset(seed=0)
        actions.append(model.predict(obs, deterministic=True)[0])
    assert np.array_equal(actions[0], actions[1])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"method": "ppoo"}, r"'ppoo' is not a method \(allowed: .*\); did you mean 'ppo'"),
        (
            {"method": "ppo", "overrides": ["learnin_rate=1"]},
            r"learnin_rate: unknown key .* did you mean 'learning_rate'",
        ),
        ({"method": "ppo", "overrides": ["n_steps=many"]}, r"n_steps: 'many' has the wrong type"),
        ({"method": "ppo", "overrides": ["novalue"]}, r"--set: 'novalue' is not key=value"),
        ({"method": "ppo", "budget": "huge"}, r"--budget: 'huge' \(allowed: smoke, quick, standard, paper\)"),
        ({"method": "ppo", "steps": 100, "overrides": ["n_steps=256"]}, r"less than one PPO rollout"),
        ({"method": "ppo", "steps": 0}, r"--steps: 0 \(allowed: >= 1\)"),
        ({"method": "ppo", "seed": EVAL_SEED_BASE}, r"--seed: .* kept for evaluation"),
        ({"method": "ppo", "device": "tpu"}, r"--device: 'tpu' \(allowed: auto, cpu, cuda\)"),
    ],
)
def test_bad_run_input_is_refused_before_anything_is_written(kwargs, message):
    with pytest.raises(ValueError, match=message):
        plan_run(scenario=TINY, **{"seed": 0, **kwargs})


def test_scenario_overrides_are_validated_and_applied():
    plan = plan_run("pid", TINY, seed=0, overrides=["scenario.traffic.vehicles=2"])
    assert plan.scenario.traffic.vehicles == 2 and plan.scenario.camera.width_px == 32
    with pytest.raises(ValueError, match=r"traffic\.vehicles: -1 is out of range"):
        plan_run("pid", TINY, seed=0, overrides=["scenario.traffic.vehicles=-1"])


def test_cli_run_exit_codes_and_json(tmp_path, capsys):
    # One real process for the entry point's exit code and stderr; the rest in-process (each process
    # imports torch and stable-baselines3 again: 3-5 s apiece).
    bad = subprocess.run(
        [sys.executable, "-m", "lkbench.cli", "run", "--method", "nope", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "is not a method" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "x").exists()

    def cli(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    pid_run = ("run", "--method", "pid", "--scenario", "straight-clear", "--seed", "1", "--out", str(tmp_path / "pid"))
    code, out, err = cli(*pid_run, "--json")
    assert code == 0, err
    assert METRICS <= set(json.loads(out))
    code, _, err = cli(*pid_run)
    assert code == 2 and "already holds a run (state: complete)" in err
    code, out, err = cli("eval", str(tmp_path / "pid"), "--trials", "2", "--json")
    assert code == 0, err
    assert METRICS <= set(json.loads(out)) and json.loads(out)["trials"] == 2
    code, out, _ = cli("show", str(tmp_path / "pid"))
    assert code == 0 and "| rmse_m |" in out and "pid (seed 1" in out
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "status.json").write_text('{"state": "running"}')
    code, _, err = cli("show", str(tmp_path / "half"))
    assert code == 2 and "not a finished run (state: running)" in err
    code, out, _ = cli("methods")
    assert code == 0 and all(name in out for name in METHODS)


def test_missing_blip_weights_fail_before_anything_is_written(tmp_path):
    from lkbench.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"semantic\.model: .* not available offline.*'template' captioner"):
        plan_run(
            "blip-fuseppo",
            TINY,
            seed=0,
            captioner="blip",
            overrides=[f"scenario.semantic.model={tmp_path / 'no-such-model'}"],
        )
    assert list(tmp_path.iterdir()) == []
    # Methods that do not observe captions do not need the weights.
    assert plan_run("ppo", TINY, seed=0, captioner="blip").scenario.semantic.captioner == "blip"


def test_eval_replaces_its_own_evaluation_only_when_asked_and_puts_another_scenario_beside_it(tmp_path):
    from lkbench.protocol import evaluate_run
    from lkbench.scenario import load_scenario

    out = tmp_path / "run"
    execute_run(
        plan_run("ppo", TINY, steps=32, seed=2, device="cpu", overrides=["n_steps=32", "batch_size=32", "n_epochs=1"]),
        out,
        show_progress=False,
    )
    kept = (out / "eval.json").read_bytes()
    beside = evaluate_run(out, trials=3)
    assert beside["episodes"] == 3 and (out / "reevaluations" / "eval-tiny-3trials.json").is_file()
    assert (out / "eval.json").read_bytes() == kept
    own = evaluate_run(out, trials=3, replace=True)
    assert own["episodes"] == 3 and json.loads((out / "eval.json").read_text())["trials"] == 3
    other = evaluate_run(out, trials=2, other=load_scenario("night-rain"))
    assert other["scenario"] == "night-rain" and other["trained_on"] == "tiny"
    assert (out / "eval-night-rain.json").is_file() and (out / "eval_steps-night-rain.parquet").is_file()
    assert json.loads((out / "eval.json").read_text())["trials"] == 3  # never over the run's own
    # Trial seeds are the evaluation range, above every training seed (which plan_run caps below it).
    assert pd.read_parquet(out / "eval_steps.parquet")["trial"].nunique() == 3
    episodes = pd.read_parquet(out / "eval_episodes.parquet")
    assert episodes["seed"].tolist() == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1, EVAL_SEED_BASE + 2]
    assert (out / "eval_episodes-night-rain.parquet").is_file()
    assert {"lane_width_m", "target_speed_kmh", "eval_seed_base", "trials", "ci95", "wall_s"} <= set(other)
    assert other["lane_width_m"] == load_scenario("night-rain").road.lane_width_m
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "status.json").write_text('{"state": "interrupted"}')
    with pytest.raises(RunInputError, match=r"not a finished run \(state: interrupted\)"):
        evaluate_run(tmp_path / "half")
    with pytest.raises(RunInputError, match=r"--trials: 0"):
        evaluate_run(out, trials=0)


def _tiny_ppo_plan(steps: int):
    """PPO on TINY in rollouts of 32 steps, one evaluation trial: the resume tests' run."""
    return plan_run(
        "ppo",
        TINY,
        steps=steps,
        seed=3,
        device="cpu",
        eval_trials=1,
        overrides=["n_steps=32", "batch_size=32", "n_epochs=1"],
    )


def test_an_interrupted_run_resumes_from_its_last_checkpoint(tmp_path, monkeypatch):
    from lkbench import runner

    plan = _tiny_ppo_plan(steps=96)
    out = tmp_path / "run"
    real_step = runner._TrainLog.step

    def interrupt_at_80(self, timestep, *args):
        if timestep >= 80:
            raise KeyboardInterrupt
        real_step(self, timestep, *args)

    monkeypatch.setattr(runner._TrainLog, "step", interrupt_at_80)
    with pytest.raises(KeyboardInterrupt):
        execute_run(plan, out, show_progress=False)
    monkeypatch.setattr(runner._TrainLog, "step", real_step)
    assert RunFolder(out).state() == "interrupted" and not (out / "model.zip").exists()
    checkpoint, steps = RunFolder(out).last_checkpoint()
    # PPO learns in rollouts of 32: checkpoints every whole rollout, saved after its update.
    assert steps == 64 and checkpoint.name == "model_64_steps.zip"
    logged = pd.read_csv(out / "train.csv")
    with pytest.raises(RunInputError, match="already holds a run"):
        execute_run(plan, out, show_progress=False)

    result = execute_run(plan_from_folder(out), out, show_progress=False, resume=True)
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "complete" and status["resumed_from_step"] == 64 and result["episodes"] == 1
    model = load_policy(METHODS["ppo"], out / "model.zip")
    assert model.num_timesteps == 96  # exactly the budget: 64 + one rollout of 32
    resumed = pd.read_csv(out / "train.csv")
    kept = logged[logged.timestep <= 64]  # TINY's episodes last at most 60 steps: at least one
    assert len(kept) > 0 and resumed.iloc[: len(kept)].equals(kept) and resumed.timestep.is_monotonic_increasing
    assert resumed.timestep.max() <= 96
    with pytest.raises(RunInputError, match="already complete"):
        execute_run(plan_from_folder(out), out, show_progress=False, resume=True)

    # Killed after training and evaluation but before its status said so: resuming trains nothing.
    model_bytes, log_bytes = (out / "model.zip").read_bytes(), (out / "train.csv").read_bytes()
    (out / "status.json").write_text('{"state": "running"}')
    execute_run(plan_from_folder(out), out, show_progress=False, resume=True)
    assert RunFolder(out).state() == "complete"
    assert (out / "model.zip").read_bytes() == model_bytes and (out / "train.csv").read_bytes() == log_bytes


def _run_stopped_at(plan, out, timestep_wanted: int, monkeypatch) -> RunFolder:
    """Run ``plan`` into ``out`` and send this process SIGTERM once training logs ``timestep_wanted``,
    as ``kill PID`` would; the run must end by raising KeyboardInterrupt."""
    import os
    import signal
    import threading

    from lkbench import runner

    assert threading.current_thread() is threading.main_thread()  # where the run takes its signals
    real_step = runner._TrainLog.step

    def step(self, timestep, *args):
        real_step(self, timestep, *args)
        if timestep == timestep_wanted:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(runner._TrainLog, "step", step)
    with pytest.raises(KeyboardInterrupt):
        execute_run(plan, out, show_progress=False)
    monkeypatch.undo()
    return RunFolder(out)


def test_a_run_asked_to_stop_saves_a_resume_point_at_its_last_rollout_and_goes_on_from_it(tmp_path, monkeypatch):
    from lkbench import runner

    plan = _tiny_ppo_plan(steps=96)
    out = tmp_path / "run"
    run = _run_stopped_at(plan, out, 80, monkeypatch)
    # The rollout begun at step 64 taught nothing yet: the model stands at 64, as its checkpoint does.
    assert run.state() == "interrupted" and run.resume_point() == (out / "resume" / "model_64_steps.zip", 64)
    assert load_policy(METHODS["ppo"], out / "resume" / "model_64_steps.zip").num_timesteps == 64
    assert not (out / "resume" / "replay").exists()  # PPO keeps no replay buffer
    stopped = run.read_status()
    here = yaml.safe_load(run.config_path.read_text())["machine"]
    assert stopped["machines"] == [here] and here["kernels"] and here["cpus"] == os.cpu_count()
    # Resumed on another machine: the run lists both, in the order they worked on it.
    elsewhere = {**here, "processor": "another CPU", "kernels": "DEFAULT"}
    monkeypatch.setattr(runner, "machine_record", lambda threads, device: elsewhere)
    execute_run(plan_from_folder(out), out, show_progress=False, resume=True)
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "complete" and status["resumed_from_step"] == 64
    assert run.machines() == status["machines"] == [here, elsewhere]
    # Its time counts both parts: the first one's, from start to stop, and this one's.
    first_part_s = stopped["stopped_unix"] - stopped["started_unix"]
    assert status["earlier_wall_s"] == pytest.approx(first_part_s) and first_part_s > 0
    assert (
        run.wall_s()
        == status["wall_s"]
        == pytest.approx(first_part_s + status["finished_unix"] - status["started_unix"])
    )
    assert "replay_transitions_restored" not in status
    assert load_policy(METHODS["ppo"], out / "model.zip").num_timesteps == 96
    assert not (out / "resume").exists()  # training has ended: nothing resumes from it


def test_a_stopped_ddpg_run_resumes_with_its_replay_buffer(tmp_path, monkeypatch):
    plan = plan_run("ddpg", TINY, steps=200, seed=3, device="cpu", eval_trials=1, overrides=["learning_starts=20"])
    out = tmp_path / "run"
    run = _run_stopped_at(plan, out, 50, monkeypatch)
    # Checkpoints every 40 steps; the stop came in at step 51, whose transition is dropped: 50 kept.
    assert run.last_checkpoint()[1] == 40 and run.resume_point()[1] == 50
    assert json.loads((out / "resume" / "replay" / "replay.json").read_text())["pos"] == 50
    assert len(pd.read_csv(out / "train.csv")) > 0
    execute_run(plan_from_folder(out), out, show_progress=False, resume=True)
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "complete" and status["resumed_from_step"] == 50
    assert status["replay_transitions_restored"] == 50
    # DDPG collects in chunks of train_freq (4) steps: resumed at 50, its last chunk ends at 202.
    assert load_policy(METHODS["ddpg"], out / "model.zip").num_timesteps == 202
    assert not (out / "resume").exists()


def test_a_ddpg_resume_point_without_its_replay_buffer_says_so(tmp_path, monkeypatch, capsys):
    plan = plan_run("ddpg", TINY, steps=120, seed=3, device="cpu", eval_trials=1, overrides=["learning_starts=20"])
    out = tmp_path / "run"
    run = _run_stopped_at(plan, out, 50, monkeypatch)
    shutil.rmtree(out / "resume" / "replay")  # as in a copy of the folder without its ignored files
    capsys.readouterr()
    execute_run(plan_from_folder(out), out, show_progress=False, resume=True)
    assert "the resume point has no replay buffer" in capsys.readouterr().err
    assert run.read_status()["replay_transitions_restored"] == 0


def test_a_stop_that_comes_with_the_last_rollout_keeps_the_trained_model(tmp_path, monkeypatch):
    plan = _tiny_ppo_plan(steps=64)
    out = tmp_path / "run"
    # The last step: its rollout's update still runs and training has ended.
    run = _run_stopped_at(plan, out, 64, monkeypatch)
    assert run.state() == "interrupted" and not (out / "resume").exists()
    assert load_policy(METHODS["ppo"], out / "model.zip").num_timesteps == 64
    _, steps, trained = resume_point(plan, run)
    assert (steps, trained) == (64, True)  # resuming only evaluates


def test_a_runs_time_adds_up_its_parts_and_is_unknown_where_a_part_went_unrecorded(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.path.mkdir()

    def status(**fields):
        run.status_path.write_text(json.dumps(fields))

    status(state="interrupted", started_unix=1000.0, stopped_unix=1060.0, resumed_from_step=64, earlier_wall_s=40.0)
    assert run.earlier_wall_s() == 100.0
    # Killed: the part ended at the folder's newest write.
    status(state="running", started_unix=1000.0, resumed_from_step=0, earlier_wall_s=0.0)
    log = run.path / "train.csv"
    log.write_text("timestep\n")
    os.utime(log, (1030.0, 1030.0))
    os.utime(run.status_path, (1000.0, 1000.0))
    assert run.earlier_wall_s() == 30.0
    # An older lkbench kept no time of earlier parts: known only for the first part, which wrote config.yaml.
    status(state="interrupted", started_unix=1000.0, stopped_unix=1060.0)
    run.config_path.write_text("seed: 0\n")
    os.utime(run.config_path, (1000.2, 1000.2))
    assert run.earlier_wall_s() == 60.0
    os.utime(run.config_path, (900.0, 900.0))  # written by an earlier part: this one was resumed
    assert run.earlier_wall_s() is None
    status(state="interrupted", started_unix=1000.0, stopped_unix=1060.0, resumed_from_step=64)
    assert run.earlier_wall_s() is None
    status(state="complete", wall_s=500.0, resumed_from_step=64)
    assert run.wall_s() is None
    status(state="complete", wall_s=500.0, resumed_from_step=64, earlier_wall_s=200.0)
    assert run.wall_s() == 500.0
    status(state="complete", wall_s=500.0, resumed_from_step=0)
    assert run.wall_s() == 500.0


def test_a_runs_machines_are_its_statuss_or_for_a_first_part_its_configs(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.path.mkdir()
    first, second = {"processor": "A"}, {"processor": "B"}
    run.config_path.write_text(yaml.safe_dump({"machine": first}))
    os.utime(run.config_path, (1000.2, 1000.2))

    def status(**fields):
        run.status_path.write_text(json.dumps(fields))

    status(state="complete", started_unix=1000.0, resumed_from_step=64, machines=[first, second])
    assert run.machines() == [first, second]
    # An older lkbench recorded no machines: config.yaml's is the first part's, so the whole story
    # only for a run that was never resumed.
    status(state="interrupted", started_unix=1000.0, stopped_unix=1060.0)
    assert run.machines() == [first]
    status(state="complete", started_unix=1000.0, resumed_from_step=64, earlier_wall_s=10.0)
    assert run.machines() is None
    os.utime(run.config_path, (900.0, 900.0))  # written by an earlier part: this one was resumed
    status(state="interrupted", started_unix=1000.0, stopped_unix=1060.0)
    assert run.machines() is None


class _Logger:
    def record(self, key, value):
        pass


def _info(lane, headway=None, end_reason=None):
    rewards = {"lane": lane, "center": -0.1, "speed": 0.0, "lidar": 5.0, "total": 0.4}
    if headway is not None:
        rewards["headway"] = headway
    return {"offset_m": 0.2, "speed_kmh": 18.0, "rewards": rewards, "end_reason": end_reason}


def test_the_training_log_says_how_each_episode_ended_and_what_each_reward_term_paid(tmp_path):
    path = tmp_path / "train.csv"
    # A run of an lkbench before the end reason and the terms, resumed from step 100: its rows kept, the rest empty.
    path.write_text(
        "timestep,return,length,mean_abs_offset_m,mean_speed_kmh\n60,1.5,60,0.3,17.0\n120,2.0,60,0.2,18.0\n"
    )
    log = _TrainLog(path, total_steps=300, n_envs=2, show_progress=False, resume_from=100)
    log.step(101, [False, False], [_info(1.0), _info(0.6, headway=-0.5)], _Logger())
    log.step(102, [True, False], [_info(0.5, end_reason="lidar_proximity"), _info(0.4, headway=0.0)], _Logger())
    log.step(103, [False, True], [_info(0.9), _info(0.2, headway=-1.0, end_reason="duration")], _Logger())
    log.close()
    logged = pd.read_csv(path)
    assert list(logged.columns) == list(TRAIN_LOG_COLUMNS) and list(logged.timestep) == [60, 102, 103]
    assert pd.isna(logged.end_reason[0]) and np.isnan(logged.mean_lane_term[0])
    first, second = logged.iloc[1], logged.iloc[2]
    assert (first.end_reason, first.length, first["return"]) == ("lidar_proximity", 2, pytest.approx(0.8))
    assert first.mean_lane_term == pytest.approx(0.75) and first.mean_lidar_term == pytest.approx(5.0)
    assert np.isnan(first.mean_headway_term)  # its reward has no headway term
    assert (second.end_reason, second.length) == ("duration", 3)
    assert second.mean_lane_term == pytest.approx(0.4) and second.mean_headway_term == pytest.approx(-0.5)
