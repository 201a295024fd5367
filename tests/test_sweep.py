"""`lkbench sweep`: validation, one folder per run, skip / resume / fail alone, locks, SIGKILL, Ray = local."""

import json
import os
import signal
import statistics
import subprocess
import sys
import time

import pytest
import yaml

from lkbench.compare import compare
from lkbench.run_folder import RunFolder, exclusive_lock
from lkbench.sweep import (
    RAY_INSTALL,
    RAY_LEAN_ENVIRONMENT,
    Outcome,
    RayBackend,
    SweepError,
    _Progress,
    load_sweep,
    open_backend,
    plan_tasks,
    run_sweep,
    run_task,
    start_local_ray,
    sweep_from_dict,
)

TINY = """name: tiny
road:
  segments:
    - straight: {length_m: 60}
traffic: {vehicles: 1}
episode: {duration_s: 3.0}
lidar: {beams: 30}
"""
BROKEN = "name: broken\nroad:\n  lanes: -3\n  segments: [{straight: {length_m: 50}}]\n"


@pytest.fixture
def scenarios(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    (tmp_path / "broken.yaml").write_text(BROKEN)
    return tmp_path


def spec(tmp_path, **fields):
    """A sweep of the tiny scenario; no comparison at its end (tests/test_cli_input.py checks that step)."""
    return sweep_from_dict(
        {
            "methods": ["pid"],
            "scenarios": [str(tmp_path / "tiny.yaml")],
            "seeds": [0],
            "trials": 1,
            "out": str(tmp_path / "out"),
            "compare": False,
            **fields,
        },
        "test",
    )


def cli(*args, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "lkbench.cli", "sweep", *args], capture_output=True, text=True, **kwargs
    )


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"methods": ["ppo", "dqn"]}, r"test: methods: .*unknown method\(s\) dqn \(allowed: blip-fuseppo"),
        ({"seeds": [1_000_000]}, r"test: seeds: .*seed\(s\) \[1000000\] \(allowed: 0\.\.999999"),
        ({"budget": "huge"}, r"test: budget: .*'huge' \(allowed: smoke, quick, standard, paper\)"),
        ({"scenarios": ["nowhere"]}, r"test: scenarios: .*no scenario file or shipped scenario nowhere"),
        ({"workers": 0}, r"test: workers: 0 is out of range"),
        ({"backend": "slurm"}, r"test: backend: "),
        ({"wrokers": 2}, r"test: wrokers: unknown key .*did you mean 'workers'"),
        ({"eval_trials_per_scenario": {"night-rain": 5}}, r"night-rain not in eval_scenarios \(allowed: none"),
        (
            {"eval_scenarios": ["night-rain"], "eval_trials_per_scenario": {"night-rain": 0}},
            r"per_scenario.night-rain: 0 is out of range",
        ),
    ],
)
def test_bad_sweeps_name_the_field_and_what_is_allowed(tmp_path, scenarios, fields, message):
    with pytest.raises(SweepError, match=message):
        spec(tmp_path, **fields)


def test_sweep_file_errors_exit_2_without_a_traceback(tmp_path):
    (tmp_path / "bad.yaml").write_text(
        "methods: [ppo]\nseeds: [0]\nout: x\nscenarios: [curved-traffic]\nworkers: many\n"
    )
    result = cli(str(tmp_path / "bad.yaml"))
    assert result.returncode == 2 and "bad.yaml: workers:" in result.stderr and "Traceback" not in result.stderr
    (tmp_path / "list.yaml").write_text("- ppo\n")
    assert "a sweep file is a mapping" in cli(str(tmp_path / "list.yaml")).stderr
    assert "file not found" in cli(str(tmp_path / "none.yaml")).stderr
    missing = cli("--methods", "pid", "--seeds", "0,x")
    assert missing.returncode == 2 and "--seeds: '0,x' is not a comma-separated list" in missing.stderr


def test_options_override_the_file_and_name_one_folder_per_run(tmp_path, scenarios):
    (tmp_path / "sweep.yaml").write_text(
        f"methods: [ppo, pid]\nscenarios: [{tmp_path / 'tiny.yaml'}]\n"
        f"seeds: [0, 1]\nout: {tmp_path / 'out'}\nworkers: 2\n"
    )
    loaded = load_sweep(tmp_path / "sweep.yaml", {"seeds": [3]})
    names = [task.name for task in plan_tasks(loaded)]
    assert loaded.workers == 2 and names == ["tiny__ppo__seed3", "tiny__pid__seed3"]


def test_run_folders_are_absolute_and_recorded_as_given(tmp_path, scenarios, monkeypatch):
    monkeypatch.chdir(tmp_path)
    task = plan_tasks(spec(tmp_path, out="runs/here"))[0]
    assert task.folder == str(tmp_path / "runs" / "here" / "tiny__pid__seed0")
    assert task.shown_folder == "runs/here/tiny__pid__seed0"


def test_a_broken_scenario_stops_the_sweep_before_any_run_and_finished_runs_are_skipped(tmp_path, scenarios):
    broken = spec(
        tmp_path,
        methods=["pid"],
        seeds=[0, 1],
        scenarios=[str(tmp_path / "broken.yaml"), str(tmp_path / "tiny.yaml")],
        eval_scenarios=[str(tmp_path / "tiny.yaml")],
    )
    with pytest.raises(SweepError, match=r"broken.yaml: road.lanes: -3 is out of range"):
        run_sweep(broken, show=False)
    assert not (tmp_path / "out").exists()
    sweep = spec(tmp_path, seeds=[0, 1], eval_scenarios=[str(tmp_path / "tiny.yaml")])
    first = {os.path.basename(o.folder): o.state for o in run_sweep(sweep, show=False)}
    assert first == {"tiny__pid__seed0": "done", "tiny__pid__seed1": "done"}
    assert (tmp_path / "out" / "tiny__pid__seed0" / "eval_episodes-tiny.parquet").is_file()
    finished = (tmp_path / "out" / "tiny__pid__seed0" / "status.json").read_text()
    again = {os.path.basename(o.folder): o.state for o in run_sweep(sweep, show=False)}
    assert again == {"tiny__pid__seed0": "skipped", "tiny__pid__seed1": "skipped"}
    assert (tmp_path / "out" / "tiny__pid__seed0" / "status.json").read_text() == finished
    record = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert len(record["outcomes"]) == 2 and record["spec"]["methods"] == ["pid"]
    # An evaluation on another scenario cut short before its JSON (written last) is made again.
    (tmp_path / "out" / "tiny__pid__seed1" / "eval-tiny.json").unlink()
    third = {os.path.basename(o.folder): o.state for o in run_sweep(sweep, show=False)}
    assert third == {"tiny__pid__seed0": "skipped", "tiny__pid__seed1": "done"}
    assert (tmp_path / "out" / "tiny__pid__seed1" / "eval-tiny.json").is_file()


def test_each_other_scenario_is_driven_with_its_own_trials_and_runs_fit_the_cores(tmp_path, scenarios):
    (tmp_path / "tiny2.yaml").write_text(TINY.replace("name: tiny", "name: tiny2"))
    others = [str(tmp_path / "tiny.yaml"), str(tmp_path / "tiny2.yaml")]
    sweep = spec(tmp_path, eval_scenarios=others, eval_trials=1, eval_trials_per_scenario={others[1]: 3})
    assert [o.state for o in run_sweep(sweep, show=False)] == ["done"]
    run = tmp_path / "out" / "tiny__pid__seed0"
    assert json.loads((run / "eval-tiny.json").read_text())["trials"] == 1
    assert json.loads((run / "eval-tiny2.json").read_text())["trials"] == 3
    crowded = spec(tmp_path, workers=os.cpu_count(), threads=2)
    with pytest.raises(SweepError, match=rf"workers x threads: {os.cpu_count()} x 2 \(allowed: at most"):
        run_sweep(crowded, show=False)


PID_FACTORY = "baselines.classical:LaneKeepingAssistant"


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"methods": []}, r"test: methods, policies: both empty \(allowed: at least one method or outside policy\)"),
        (
            {"policies": [{"policy": "nowhere/model.zip"}]},
            r"test: policies\[0\]\.policy: no such file 'nowhere/model.zip' \(allowed: a stable-baselines3",
        ),
        (
            {"policies": [{"policy": PID_FACTORY, "name": "pid"}]},
            r"policies: pid named twice with one seed, or as a method",
        ),
        (
            {"policies": [{"policy": PID_FACTORY}, {"policy": PID_FACTORY, "observation": "none"}]},
            r"policies: policy:classical.LaneKeepingAssistant named twice with one seed",
        ),
        ({"policies": [{"policy": PID_FACTORY, "seed": -1}]}, r"test: policies\[0\]\.seed: -1 is out of range"),
        ({"policies": [{"policy": PID_FACTORY, "algoo": "ppo"}]}, r"test: policies\[0\]\.algoo: unknown key"),
    ],
)
def test_bad_policy_entries_name_the_field(tmp_path, scenarios, fields, message):
    with pytest.raises(SweepError, match=message):
        spec(tmp_path, **fields)


def test_outside_policies_are_evaluated_beside_the_methods_runs(tmp_path, scenarios):
    sweep = spec(
        tmp_path,
        policies=[
            {"policy": PID_FACTORY, "name": "policy:pid", "seed": 2},
            {"policy": PID_FACTORY, "observation": "none"},
        ],
        eval_scenarios=["straight-clear"],
        set=["scenario.traffic.vehicles=0"],
    )
    names = ["tiny__pid__seed0", "tiny__policy-pid__seed2", "tiny__policy-classical.LaneKeepingAssistant__seed0"]
    assert [task.name for task in plan_tasks(sweep)] == names
    assert {os.path.basename(o.folder): o.state for o in run_sweep(sweep, show=False)} == dict.fromkeys(names, "done")
    out = tmp_path / "out"
    results = {name: json.loads((out / name / "eval.json").read_text()) for name in names}
    assert results["tiny__policy-pid__seed2"]["rmse_m"] == results["tiny__pid__seed0"]["rmse_m"]
    assert (results["tiny__policy-pid__seed2"]["method"], results["tiny__policy-pid__seed2"]["seed"]) == (
        "policy:pid",
        2,
    )
    config = yaml.safe_load((out / "tiny__policy-pid__seed2" / "config.yaml").read_text())
    assert config["scenario"]["traffic"]["vehicles"] == 0 and config["budget"] == "smoke"
    assert config["command"][:4] == ["lkbench", "eval", "--policy", PID_FACTORY]
    assert (out / "tiny__policy-pid__seed2" / "eval_episodes-straight-clear.parquet").is_file()
    report = compare([out], tmp_path / "cmp")
    grouped = {(a.group.method, a.group.scenario, tuple(a.group.seeds)) for a in report.aggregates}
    assert grouped == {
        (method, scenario, seeds)
        for method, seeds in (("pid", (0,)), ("policy:pid", (2,)), ("policy:classical.LaneKeepingAssistant", (0,)))
        for scenario in ("tiny", "straight-clear")
    }
    assert report.left_out == []
    again = {os.path.basename(o.folder): o.state for o in run_sweep(sweep, show=False)}
    assert again == dict.fromkeys(names, "skipped")


def test_two_sweeps_on_one_folder_refuse_and_a_locked_run_is_not_touched(tmp_path, scenarios):
    sweep = spec(tmp_path)
    with exclusive_lock(tmp_path / "out" / ".locks" / "sweep.lock") as mine:
        assert mine
        with pytest.raises(SweepError, match=r"is in use by another sweep \(process \d+: "):
            run_sweep(sweep, show=False)
    task = plan_tasks(sweep)[0]
    with RunFolder(task.folder).lock():
        assert run_task(task).state == "locked"
    assert not (tmp_path / "out" / task.name).exists()
    assert run_task(task).state == "done" and RunFolder(tmp_path / "out" / task.name).state() == "complete"
    (tmp_path / "out" / task.name / "status.json").write_text('{"state": "interrupted"}')
    with RunFolder(task.folder).lock():
        resumed = subprocess.run(
            [sys.executable, "-m", "lkbench.cli", "run", "--resume", task.folder], capture_output=True, text=True
        )
    assert resumed.returncode == 2 and "is being worked on by another process (pid " in resumed.stderr
    # A fresh run takes the lock too, so a sweep meanwhile sees its folder taken, and refuses a taken one.
    fresh = str(tmp_path / "out" / "fresh")
    with RunFolder(fresh).lock():
        command = ["run", "--method", "pid", "--scenario", task.scenario, "--out", fresh]
        started = subprocess.run(
            [sys.executable, "-m", "lkbench.cli", *command],
            capture_output=True,
            text=True,
        )
    assert started.returncode == 2 and f"--out: {fresh} is being worked on by another process" in started.stderr
    assert not os.path.exists(fresh)


def _sweep_killed_at_first_checkpoint(tmp_path, how: signal.Signals) -> tuple[list[str], int]:
    """Start a pid + ppo sweep in a session of its own, send its process group ``how`` once ppo has
    written a checkpoint (``kill -SIG -PGID``: the sweep and its worker both get it); the sweep's
    arguments and exit code."""
    args = [
        "--methods",
        "pid,ppo",
        "--scenarios",
        str(tmp_path / "tiny.yaml"),
        "--seeds",
        "0",
        "--trials",
        "1",
        "--out",
        str(tmp_path / "out"),
        "--no-compare",
    ]
    process = subprocess.Popen(
        [sys.executable, "-m", "lkbench.cli", "sweep", *args],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ppo = tmp_path / "out" / "tiny__ppo__seed0"
    deadline = time.time() + 120
    while not list((ppo / "checkpoints").glob("model_*_steps.zip")) and time.time() < deadline:
        time.sleep(0.1)
    os.killpg(process.pid, how)
    return args, process.wait(timeout=300)


def test_a_sweep_stopped_by_sigterm_marks_its_run_interrupted_and_goes_on_from_it(tmp_path, scenarios):
    args, returncode = _sweep_killed_at_first_checkpoint(tmp_path, signal.SIGTERM)
    assert returncode == 130
    assert json.loads((tmp_path / "out" / "sweep.json").read_text())["state"] == "interrupted"
    ppo = RunFolder(tmp_path / "out" / "tiny__ppo__seed0")
    assert ppo.state() == "interrupted"  # the worker's second SIGTERM (from the sweep) cut nothing short
    stopped_at = max(ppo.last_checkpoint()[1], ppo.resume_point()[1])
    rerun = cli(*args)
    assert rerun.returncode == 0, rerun.stderr
    assert "1 done, 1 skipped, 0 failed" in rerun.stdout
    assert json.loads(ppo.status_path.read_text())["resumed_from_step"] == stopped_at > 0


def test_a_sweep_killed_halfway_finishes_on_rerun_without_redoing_finished_runs(tmp_path, scenarios):
    args, _ = _sweep_killed_at_first_checkpoint(tmp_path, signal.SIGKILL)
    ppo = tmp_path / "out" / "tiny__ppo__seed0"
    assert RunFolder(tmp_path / "out" / "tiny__pid__seed0").state() == "complete"
    assert (
        RunFolder(ppo).state() == "running" and not (ppo / "model.zip").exists()
    )  # half-written: not taken as finished
    finished = (tmp_path / "out" / "tiny__pid__seed0" / "status.json").read_text()
    rerun = cli(*args)
    assert rerun.returncode == 0, rerun.stderr
    assert "1 done, 1 skipped, 0 failed" in rerun.stdout
    assert (tmp_path / "out" / "tiny__pid__seed0" / "status.json").read_text() == finished
    status = json.loads((ppo / "status.json").read_text())
    assert status["state"] == "complete" and status["resumed_from_step"] > 0


def test_time_left_counts_only_runs_still_to_do(tmp_path, scenarios):
    sweep = spec(tmp_path, seeds=[0, 1, 2])
    run_sweep(spec(tmp_path, seeds=[1]), show=False)  # seed 1 finished: a rerun skips it
    first, finished, last = plan_tasks(sweep)
    progress = _Progress(total=3, workers=1)
    run_sweep(spec(tmp_path, seeds=[0]), show=False)
    progress.outcomes.append(Outcome(first.folder, "done", 60.0))
    assert progress.line([], [finished, last]).endswith("~1 min left")  # one 60 s run to do, not two


def test_a_run_trained_before_the_sweep_adds_no_speed_and_no_time(tmp_path):
    folder = tmp_path / "trained-earlier"
    folder.mkdir()
    run = RunFolder(folder)
    run.train_log_path.write_text("timestep,return\n100000,1.0\n")
    run.write_status("complete", started_unix=time.time() - 3600)
    progress = _Progress(total=2, workers=1)
    # the sweep only added its missing evaluations: 240 s, no training
    progress.outcomes.append(Outcome(str(folder), "done", 240.0))
    line = progress.line([], [])
    assert line.endswith(" 0 training steps/s"), line  # and no time left from a 240 s "run"


def test_a_resumed_run_counts_its_earlier_parts_in_the_time_left(tmp_path, scenarios):
    first, second = plan_tasks(spec(tmp_path, seeds=[0, 1]))
    progress = _Progress(total=2, workers=1)
    RunFolder(first.folder).write_status("complete", started_unix=time.time(), earlier_wall_s=3000.0)
    progress.outcomes.append(Outcome(first.folder, "done", 600.0))  # the part after the resume
    assert progress.line([], [second]).endswith("~60 min left")  # 3,600 s a run, not 600


def test_each_run_left_is_timed_by_its_own_methods_finished_runs(tmp_path, scenarios):
    # scenario-major: pid's seeds 0-2, then ppo's
    pid_0, pid_1, pid_2, ppo_0, ppo_1, ppo_2 = plan_tasks(spec(tmp_path, methods=["pid", "ppo"], seeds=[0, 1, 2]))
    progress = _Progress(total=6, workers=1, method_of={t.folder: t.method for t in (pid_0, ppo_0, ppo_2)})
    for task, wall_s in ((pid_0, 60.0), (ppo_0, 3000.0), (ppo_2, 3000.0)):
        RunFolder(task.folder).write_status("complete", started_unix=time.time())
        progress.outcomes.append(Outcome(task.folder, "done", wall_s))
    # 2 x 60 s + 3,000 s, not 3 runs of the mean 2,020 s (101 min)
    assert progress.line([ppo_1], [pid_1, pid_2]).endswith("~52 min left")


def test_two_sweeps_share_one_open_pool_of_workers(tmp_path, scenarios):
    pool = open_backend("local", 1)
    try:
        first = run_sweep(spec(tmp_path, out=str(tmp_path / "a")), show=False, backend=pool)
        # a pool the first sweep had shut down would refuse the second sweep's run
        second = run_sweep(spec(tmp_path, seeds=[1], out=str(tmp_path / "b")), show=False, backend=pool)
    finally:
        pool.close()
    assert [o.state for o in first + second] == ["done", "done"]
    assert RunFolder(tmp_path / "b" / "tiny__pid__seed1").state() == "complete"


def test_ray_and_local_backends_make_the_same_run_folders(tmp_path, scenarios):
    pytest.importorskip("ray")
    folders = {}
    for backend in ("local", "ray"):
        sweep = spec(
            tmp_path, methods=["pid", "ppo"], seeds=[0], backend=backend, workers=2, out=str(tmp_path / backend)
        )
        outcomes = run_sweep(sweep, show=False)
        assert {o.state for o in outcomes} == {"done"}
        folders[backend] = {
            p.name: sorted(f.name for f in p.iterdir())
            for p in (tmp_path / backend).iterdir()
            if p.is_dir() and not p.name.startswith(".")
        }
    assert folders["ray"] == folders["local"] and set(folders["ray"]) == {"tiny__pid__seed0", "tiny__ppo__seed0"}


def test_ray_backend_uses_the_running_instance_and_leaves_it_running(tmp_path, scenarios):
    ray = pytest.importorskip("ray")
    start_local_ray(2)
    try:
        outcomes = run_sweep(spec(tmp_path, backend="ray", workers=1), show=False)
        assert [o.state for o in outcomes] == ["done"]
        assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2
    finally:
        ray.shutdown()


def test_local_ray_is_lean_but_a_variable_the_user_set_wins(monkeypatch):
    ray = pytest.importorskip("ray")
    for name in RAY_LEAN_ENVIRONMENT:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("RAY_enable_metrics_collection", "1")
    calls = []
    monkeypatch.setattr(ray, "init", lambda **kwargs: calls.append(kwargs))
    start_local_ray(3)
    assert os.environ["RAY_enable_metrics_collection"] == "1"
    assert os.environ["RAY_worker_niceness"] == "0" and os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
    assert calls == [{"num_cpus": 3, "include_dashboard": False, "log_to_driver": False, "configure_logging": False}]


def test_bench_sweep_refuses_zero_repeats():
    done = subprocess.run(
        [sys.executable, "-m", "lkbench.cli", "bench", "sweep", "--repeats", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "--repeats: 0 (allowed: >= 1)" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.expensive
def test_bench_sweep_times_pairs_on_both_backends(scenarios):
    pytest.importorskip("ray")
    from lkbench.bench import bench_sweep
    from lkbench.scenario import load_scenario

    result = bench_sweep(load_scenario(scenarios / "tiny.yaml"), method="pid", runs=2, repeats=2)
    for backend in ("local", "ray"):
        assert len(result[f"{backend}_speedups"]) == 2 and len(result[f"{backend}_2_workers_tasks_wall_s"]) == 2
        assert result[f"{backend}_speedup_2_workers"] == pytest.approx(statistics.median(result[f"{backend}_speedups"]))


def test_ray_missing_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(SweepError, match=r"Ray is not installed \(install it with: pip install 'lkbench\[ray\]'\)"):
        RayBackend(1, None)
    assert RAY_INSTALL == "pip install 'lkbench[ray]'"


def test_speed_counts_only_the_steps_trained_since_a_resume(tmp_path):
    folder = tmp_path / "resumed"
    folder.mkdir()
    run = RunFolder(folder)
    run.train_log_path.write_text("timestep,return\n70000,1.0\n73728,1.0\n75728,1.0\n")
    run.write_status("running", resumed_from_step=73728)
    assert run.steps_trained_since_start() == 2000  # not 75,728: those before 73,728 were trained before the resume
    run.write_status("running")  # a fresh run counts every logged step
    assert run.steps_trained_since_start() == 75728
