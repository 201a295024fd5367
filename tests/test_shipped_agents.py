"""Shipped agents: the catalogue, `lkbench eval --policy agent:NAME` repeating the committed evaluations of the
runs they came from, refusals in one line, and `lkbench agents export` round-tripping a run's own model."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from baselines.policy_file import PolicyFileError, rebuild_policy
from baselines.precision import cpu_model, kernel_isa
from lkbench.cli import main
from lkbench.metrics import METRIC_KEYS
from lkbench.outside import agent_scenario, evaluate_policy
from lkbench.plan import plan_run
from lkbench.policies import load_outside_policy
from lkbench.protocol import EVAL_BATCH, EVAL_SEED_BASE, method_env, outside_driver
from lkbench.runner import execute_run
from lkbench.shipped_agents import AGENTS_DIR, agent_card, load_agent
from lkbench.trial_video import record_trial
from tests.test_runner import TINY

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {
    "blip-fuseppo-seed4": "curved-traffic__blip-fuseppo__seed4",
    "blip-fuseppo-linear-seed3": "curved-traffic__blip-fuseppo-linear__seed3",
    "blip-fuseppo-linear-seed4": "curved-traffic__blip-fuseppo-linear__seed4",
    "ppo-pid-seed4": "curved-traffic__ppo-pid__seed4",
    "ppo-seed4": "curved-traffic__ppo__seed4",
    "vl-safe-seed4": "curved-traffic__vl-safe__seed4",
}
"""The shipped agents and the committed run folders (results/standard/runs/) they were exported from."""
TRIALS = 2
FIRST_STEPS = 5
"""On another kind of CPU only the first steps of each trial are compared: torch's kernels of another
instruction set change the actions' last bits (~1e-7), and the closed loop grows that into another drive
(measured with the kernels capped at SSE4.1 on the 2-core AMD EPYC with AVX2: steering apart by more than
1e-3 after 10 to 173 steps, trials of other lengths), while the first 5 steps agree within 1.3e-6."""
TOLERANCE = 1e-5


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def _one_error_line(capsys, *needles: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert all(needle in lines[0] for needle in needles), lines[0]
    return lines[0]


def _same_cpu_kind(machine: dict) -> bool:
    """Whether this machine's CPU and torch kernels are those the agent trained and was evaluated on."""
    return machine.get("processor") == cpu_model() and machine.get("kernels") == kernel_isa()


def _assert_repeats(committed: pd.DataFrame, logged: pd.DataFrame, machine: dict) -> None:
    """The committed per-step log of the first trials against a new one: bit for bit on the same kind of
    CPU, else the first :data:`FIRST_STEPS` steps of each trial within :data:`TOLERANCE`."""
    committed = committed[committed["trial"] < TRIALS].reset_index(drop=True)
    assert set(committed.columns) <= set(logged.columns)
    # As the newer log stores them: its floats as float32, the committed float64 ones cast alike.
    logged, committed = logged[committed.columns], committed.astype(logged[committed.columns].dtypes.to_dict())
    if _same_cpu_kind(machine):
        pd.testing.assert_frame_equal(logged, committed, check_exact=True)
        return
    first = [frame.groupby("trial").head(FIRST_STEPS).reset_index(drop=True) for frame in (logged, committed)]
    assert sorted(logged["trial"].unique()) == list(range(TRIALS))
    numeric = [c for c in committed.columns if pd.api.types.is_float_dtype(committed[c])]
    np.testing.assert_allclose(first[0][numeric].to_numpy(), first[1][numeric].to_numpy(), rtol=0, atol=TOLERANCE)
    assert first[0]["caption"].tolist() == first[1]["caption"].tolist()


def test_the_repeat_check_fails_on_another_agents_drive_on_either_kind_of_cpu():
    runs = ROOT / "results" / "standard" / "runs"
    logs = [pd.read_parquet(runs / f"curved-traffic__{m}__seed4/eval_steps.parquet") for m in ("ppo", "ppo-pid")]
    ppo, ppo_pid = logs
    ppo_first, ppo_pid_first = (log[log["trial"] < TRIALS].reset_index(drop=True) for log in (ppo, ppo_pid))
    here, elsewhere = {"processor": cpu_model(), "kernels": kernel_isa()}, {"processor": "other", "kernels": "other"}
    for machine in (here, elsewhere):
        _assert_repeats(ppo, ppo_first, machine)
        with pytest.raises(AssertionError):
            _assert_repeats(ppo, ppo_pid_first, machine)


def test_the_catalogue_lists_the_shipped_agents_with_their_committed_scores(capsys):
    assert main(["agents", "--json"]) == 0
    listed = {agent["name"]: agent for agent in json.loads(capsys.readouterr().out)["agents"]}
    assert set(listed) == set(SHIPPED)
    for name, run in SHIPPED.items():
        agent, folder = listed[name], ROOT / "results" / "standard" / "runs" / run
        assert agent["source"]["run"] == f"results/standard/runs/{run}"
        assert (agent["method"], agent["budget"], agent["steps"], agent["trained_on"]) == (
            run.split("__")[1],
            "standard",
            100_000,
            "curved-traffic",
        )
        assert agent["seed"] == int(run.rpartition("seed")[2])
        for scenario in ("curved-traffic", "night-rain", "dense-traffic"):
            suffix = "" if scenario == "curved-traffic" else f"-{scenario}"
            committed = json.loads((folder / f"eval{suffix}.json").read_text())
            shipped = agent["evaluations"][scenario]
            assert shipped["trials"] == committed["trials"] and shipped["steps_log"] == f"eval_steps{suffix}.parquet"
            assert shipped["metrics"] == {key: committed[key] for key in METRIC_KEYS if key in committed}
            assert shipped["ci95"]["rmse_m"] == committed["ci95"]["rmse_m"]
        assert agent["size_bytes"] < 3.5e6
    assert sum(agent["size_bytes"] for agent in listed.values()) < 20e6  # the goal: at most 50 MB in all

    assert main(["agents"]) == 0
    shown = capsys.readouterr().out
    heading = "blip-fuseppo, trained on curved-traffic (standard budget, 100,000 steps, seed 4), 2.8 MB"
    assert f"blip-fuseppo-seed4         {heading}" in shown
    assert "  curved-traffic       100 trials  RMSE 0.090 m [0.086, 0.094]  departures 0.00  failures 0.06" in shown
    assert shown.strip().splitlines()[-1].startswith("6 agents, 16.1 MB in ")


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_agent_repeats_its_runs_committed_per_step_log(name, tmp_path):
    card = agent_card(name)
    policy = load_outside_policy(f"agent:{name}")
    result = evaluate_policy(policy, card.training_scenario(), tmp_path / "out", trials=TRIALS)
    assert (result["method"], result["seed"], result["budget"]) == (f"agent:{card.method}", card.seed, "standard")
    committed = ROOT / card.source["run"] / card.evaluations["curved-traffic"]["steps_log"]
    _assert_repeats(pd.read_parquet(committed), pd.read_parquet(tmp_path / "out" / "eval_steps.parquet"), card.machine)


def test_the_goals_command_drives_an_agent_on_another_scenario_as_its_run_was(tmp_path, capsys):
    out = tmp_path / "night"
    argv = ["eval", "--policy", "agent:blip-fuseppo-seed4", "--scenario", "night-rain", "--trials", str(TRIALS)]
    assert main([*argv, "--out", str(out), "--json"]) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    # Its folder counts as one on night-rain (as any outside policy's), sensing as the agent trained.
    assert (result["scenario"], result["trained_on"], result["trials"]) == ("night-rain", "night-rain", TRIALS)
    card = agent_card("blip-fuseppo-seed4")
    committed = ROOT / card.source["run"] / card.evaluations["night-rain"]["steps_log"]
    _assert_repeats(pd.read_parquet(committed), pd.read_parquet(out / "eval_steps.parquet"), card.machine)


def test_load_agent_gives_the_evaluated_network_in_eval_mode_with_float32_weights():
    card = agent_card("ppo-pid-seed4")
    before = torch.random.get_rng_state()
    policy = load_agent("agent:ppo-pid-seed4")
    assert torch.equal(torch.random.get_rng_state(), before)  # loading draws nothing from the caller's stream
    assert not policy.training and {p.dtype for p in policy.parameters()} == {torch.float32}
    env = method_env(load_outside_policy("agent:ppo-pid-seed4").method("agent:ppo-pid"), card.training_scenario())
    assert policy.observation_space == env.observation_space and policy.action_space == env.action_space
    obs, _ = env.reset(seed=EVAL_SEED_BASE)
    batch = {key: np.stack([value] * EVAL_BATCH) for key, value in obs.items()}
    first, again = policy.predict(batch, deterministic=True)[0], load_agent(card).predict(batch, deterministic=True)[0]
    assert np.array_equal(first, again) and first.shape == (EVAL_BATCH, 2)
    env.close()


def _damaged_copy(tmp_path: Path, name: str) -> Path:
    for suffix in (".json", ".pt"):
        shutil.copyfile(AGENTS_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    return tmp_path / f"{name}.json"


def test_unknown_agents_and_damaged_agent_files_are_refused_in_one_line(tmp_path, capsys):
    assert main(["eval", "--policy", "agent:blip-fusepo-seed4", "--out", str(tmp_path / "o")]) == 2
    line = _one_error_line(capsys, "agent:blip-fusepo-seed4: no such agent (allowed: ", "mean 'blip-fuseppo-seed4'")
    assert all(name in line for name in SHIPPED)
    assert main(["eval", "--policy", "agent:ppo-seed4", "--algo", "ppo", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys, "--algo: not for an agent")
    assert main(["eval", "--policy", "agent:ppo-seed4", "--seed", "0", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys, "--seed: 0 for agent ppo-seed4, which was trained with seed 4")

    card = _damaged_copy(tmp_path, "ppo-seed4")
    weights = card.with_suffix(".pt")
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    assert main(["eval", "--policy", f"agent:{card}", "--trials", "1", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys, f"{weights}: a damaged agent weights file (SHA-256 ")
    card.write_text(card.read_text()[:300])
    assert main(["eval", "--policy", f"agent:{card}", "--trials", "1", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys, f"{card}: not readable JSON")
    assert not (tmp_path / "o" / "status.json").exists()


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """A finished ppo and ddpg run on the tiny scenario (smoke budget: 32 px camera), 2 trials each."""
    root = tmp_path_factory.mktemp("tiny")
    scenario = TINY
    overrides = {"ppo": ["n_steps=32", "batch_size=32", "n_epochs=1"], "ddpg": ["learning_starts=50"]}
    for method, steps in (("ppo", 64), ("ddpg", 96)):
        plan = plan_run(method, scenario, steps=steps, seed=1, eval_trials=2, device="cpu", overrides=overrides[method])
        execute_run(plan, root / method, show_progress=False)
    return root


@pytest.mark.parametrize("method", ["ppo", "ddpg"])
def test_an_exported_agent_evaluates_exactly_as_its_runs_own_model(method, tiny_runs, tmp_path, capsys):
    run = tiny_runs / method
    assert main(["agents", "export", str(run), "--name", f"tiny-{method}", "--out", str(tmp_path / "agents")]) == 0
    card_path = tmp_path / "agents" / f"tiny-{method}.json"
    assert f"wrote {card_path}" in capsys.readouterr().out
    card = agent_card(f"agent:{card_path}")
    assert card.data["weights"]["bytes"] == (tmp_path / "agents" / f"tiny-{method}.pt").stat().st_size
    steps = {"ppo": 64, "ddpg": 96}[method]
    assert (card.method, card.seed, card.steps, card.budget, card.trained_on) == (method, 1, steps, "smoke", "tiny")
    committed = json.loads((run / "eval.json").read_text())
    assert card.evaluations["tiny"]["metrics"] == {key: committed[key] for key in METRIC_KEYS}

    # Without --scenario it drives the scenario it trained on: the run's own evaluation again, bit for bit.
    out, video = tmp_path / "agent", tmp_path / "trial0.mp4"
    argv = ["eval", "--policy", f"agent:{card_path}", "--trials", "2", "--out", str(out), "--video", str(video)]
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert {key: result[key] for key in METRIC_KEYS} == {key: committed[key] for key in METRIC_KEYS}
    for log in ("eval_steps", "eval_episodes"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / f"{log}.parquet"), pd.read_parquet(run / f"{log}.parquet"))
    assert video.stat().st_size > 0

    # The video's drive is the evaluation's trial 0.
    policy = load_outside_policy(f"agent:{card_path}")
    scenario, row = agent_scenario(card, card.training_scenario()), policy.method("agent:x")
    replay = record_trial(row, scenario, outside_driver(policy, row, scenario), tmp_path / "again.mp4")
    logged = pd.read_parquet(run / "eval_steps.parquet")
    replayed = replay.steps.astype(logged.dtypes.to_dict())  # its floats as the log stores them (float32)
    pd.testing.assert_frame_equal(replayed, logged[logged["trial"] == 0].reset_index(drop=True))
    # And trial 1's (reset with its own seed, in its own row of the batch), numbered 0 in its rollout.
    replay = record_trial(row, scenario, outside_driver(policy, row, scenario), tmp_path / "one.mp4", trial=1)
    second = logged[logged["trial"] == 1].reset_index(drop=True).assign(trial=0)
    assert len(second) > 0
    pd.testing.assert_frame_equal(replay.steps.astype(logged.dtypes.to_dict()), second)

    # Its folder is driven again elsewhere, as any outside policy's is.
    assert main(["eval", str(out), "--scenario", "straight-clear", "--trials", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scenario"] == "straight-clear"

    assert main(["agents", "export", str(run), "--name", f"tiny-{method}", "--out", str(tmp_path / "agents")]) == 2
    _one_error_line(capsys, "--out: ", "already holds tiny-", "--replace")


def test_a_ddpg_agent_leaves_its_target_networks_out_and_rebuilds_them_from_the_online_ones(tiny_runs, tmp_path):
    out = tmp_path / "agents"
    for method in ("ppo", "ddpg"):
        assert main(["agents", "export", str(tiny_runs / method), "--name", f"tiny-{method}", "--out", str(out)]) == 0
    weights = torch.load(out / "tiny-ddpg.pt", weights_only=True)
    assert not [key for key in weights if key.startswith(("actor_target.", "critic_target."))]
    policy = load_agent(f"agent:{out / 'tiny-ddpg.json'}")
    for target, online in ((policy.actor_target, policy.actor), (policy.critic_target, policy.critic)):
        for (name, value), (_, copied) in zip(online.state_dict().items(), target.state_dict().items(), strict=True):
            assert torch.equal(value, copied), name
    # Another network's weights are refused, naming what does not fit.
    with pytest.raises(PolicyFileError, match=r"not this network's weights \(\d+ tensors missing: "):
        rebuild_policy(agent_card(f"agent:{out / 'tiny-ddpg.json'}").data["policy"], out / "tiny-ppo.pt")


def test_the_agents_of_a_folder_are_listed_like_the_shipped_ones(tiny_runs, tmp_path, capsys):
    out = tmp_path / "agents"
    for method in ("ppo", "ddpg"):
        assert main(["agents", "export", str(tiny_runs / method), "--name", f"tiny-{method}", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["agents", "--dir", str(out), "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed["folder"] == str(out) and [a["name"] for a in listed["agents"]] == ["tiny-ddpg", "tiny-ppo"]
    assert main(["agents", "--dir", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("2 agents, ") and last.endswith(f"--policy agent:{out / 'NAME.json'} drives one")
    assert main(["agents", "--dir", str(tmp_path / "none")]) == 2
    _one_error_line(capsys, f"{tmp_path / 'none'}: no such folder")


def test_a_family_agents_own_evaluation_is_listed_as_its_test_levels(capsys):
    folder = Path(__file__).resolve().parents[1] / "results" / "generalisation" / "agents"
    assert main(["agents", "--dir", str(folder)]) == 0
    lines = capsys.readouterr().out.splitlines()
    first = lines.index(next(line for line in lines if line.startswith("procedural-ppo-seed0 ")))
    driven_on = [re.match(r"\s+(.+?)\s+\d+ trials", line).group(1) for line in lines[first + 1 : first + 7]]
    assert driven_on[0] == "procedural-family (test levels)"
    assert "procedural-family (training levels)" in driven_on and "curved-traffic" in driven_on
