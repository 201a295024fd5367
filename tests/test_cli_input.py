"""Bad input and first contact: every case gets one line naming the file or flag, exit 2, no traceback."""

import json
import os
import stat
from pathlib import Path

import pytest
import yaml

from lkbench.atomic import write_json
from lkbench.cli import build_parser, main
from lkbench.plan import plan_run
from lkbench.runner import execute_run
from lkbench.scenario import scenario_from_dict

TINY = scenario_from_dict(
    {
        "name": "tiny",
        "road": {"segments": [{"straight": {"length_m": 80}}]},
        "episode": {"duration_s": 3.0},
        "lidar": {"beams": 30},
    }
)


def _commands(parser, prefix=()):
    """Every command path of the parser: (), ("scenario",), ("scenario", "validate"), ..."""
    yield prefix
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield from _commands(sub, prefix + (name,))


@pytest.mark.parametrize("command", list(_commands(build_parser())), ids=lambda c: " ".join(c) or "lkbench")
def test_help_of_every_command_prints_and_exits_0(command, capsys):
    with pytest.raises(SystemExit) as exited:
        main([*command, "--help"])
    assert exited.value.code == 0 and "usage: lkbench" in capsys.readouterr().out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A finished pid run and a finished ppo run (tiny road, one trial each)."""
    root = tmp_path_factory.mktemp("runs")
    execute_run(plan_run("pid", TINY, seed=0, eval_trials=1), root / "pid", show_progress=False)
    plan = plan_run(
        "ppo",
        TINY,
        steps=64,
        seed=0,
        eval_trials=1,
        device="cpu",
        overrides=["n_steps=32", "batch_size=32", "n_epochs=1"],
    )
    execute_run(plan, root / "ppo", show_progress=False)
    return root


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _one_error_line(capsys, *needles):
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert all(needle in lines[0] for needle in needles), lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "damage", [lambda b: b[: len(b) // 3], lambda b: b"not a zip file at all"], ids=["truncated", "garbage"]
)
def test_eval_of_a_broken_model_names_the_file(runs, tmp_path, capsys, damage):
    run = _copy(runs / "ppo", tmp_path / "run")
    (run / "model.zip").write_bytes(damage((run / "model.zip").read_bytes()))
    assert main(["eval", str(run), "--trials", "1"]) == 2
    _one_error_line(capsys, f"{run / 'model.zip'}: not a readable ppo model")


@pytest.mark.parametrize("command", [["eval", "{run}", "--trials", "1"], ["run", "--resume", "{run}"]])
def test_an_unknown_method_in_config_yaml_names_that_file_not_the_flag(runs, tmp_path, capsys, command):
    run = _copy(runs / "ppo", tmp_path / "run")
    config = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**config, "method": "ppx"}))
    (run / "status.json").write_text(json.dumps({"state": "running" if command[0] == "run" else "complete"}))
    assert main([part.format(run=run) for part in command]) == 2
    line = _one_error_line(capsys, f"{run / 'config.yaml'}: method: 'ppx' is not a method", "did you mean 'ppo'")
    assert "--method" not in line


@pytest.mark.parametrize("command", [["eval", "{run}"], ["show", "{run}"], ["run", "--resume", "{run}"]])
def test_a_missing_folder_is_called_missing(tmp_path, capsys, command):
    run = tmp_path / "nowhere"
    assert main([part.format(run=run) for part in command]) == 2
    _one_error_line(capsys, f"{run}: no such folder")


def test_an_out_folder_that_cannot_be_made_is_refused(capsys):
    assert main(["run", "--method", "pid", "--seed", "0", "--out", "/proc/lkbench-cannot/run"]) == 2
    _one_error_line(capsys, "--out: cannot create or write /proc/lkbench-cannot/run")


def test_compare_leaves_a_corrupted_evaluation_out_with_the_reason(runs, tmp_path, capsys):
    folder = tmp_path / "runs"
    _copy(runs / "pid", folder / "pid")
    _copy(runs / "ppo", folder / "ppo")
    broken = _copy(runs / "ppo", folder / "ppo-broken")
    (broken / "eval.json").write_text('{"rmse_m": 0.1,')
    assert main(["compare", str(folder), "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert f"left out {broken / 'eval.json'}: not readable JSON" in out
    summary = (tmp_path / "cmp" / "summary.md").read_text()
    assert f"`{broken / 'eval.json'}`: not readable JSON" in summary


def test_show_of_a_corrupted_evaluation_names_the_file(runs, tmp_path, capsys):
    run = _copy(runs / "pid", tmp_path / "run")
    (run / "eval.json").write_text("[1, 2")
    assert main(["show", str(run)]) == 2
    _one_error_line(capsys, f"{run / 'eval.json'}: not readable JSON")
    (run / "eval.json").write_text('{"method": "pid"}')
    assert main(["show", str(run)]) == 2
    _one_error_line(capsys, f"{run / 'eval.json'}: missing seed")


def test_compare_refuses_an_out_inside_a_run_folder(runs, tmp_path, capsys):
    run = _copy(runs / "pid", tmp_path / "run")
    assert main(["compare", str(run), "--out", str(run / "comparison")]) == 2
    _one_error_line(capsys, "--out:", f"inside the run folder {run.resolve()}")
    assert not (run / "comparison").exists()


def test_sweep_runs_a_repeated_method_seed_or_scenario_once(tmp_path, capsys):
    out = tmp_path / "sweep"
    code = main(
        [
            "sweep",
            "--methods",
            "pid,pid",
            "--seeds",
            "0,0",
            "--scenarios",
            "straight-clear,straight-clear",
            "--trials",
            "1",
            "--out",
            str(out),
            "--no-compare",
        ]
    )
    err = capsys.readouterr().err
    assert code == 0 and "methods: pid listed more than once; each is run once" in err and "seeds: 0 listed" in err
    record = json.loads((out / "sweep.json").read_text())
    assert record["spec"]["methods"] == ["pid"] and len(record["outcomes"]) == 1 and record["state"] == "finished"


def test_sweep_errors_carry_one_prefix(tmp_path, capsys):
    assert (
        main(["sweep", "--methods", "", "--scenarios", "straight-clear", "--seeds", "0", "--out", str(tmp_path)]) == 2
    )
    assert capsys.readouterr().err.strip() == (
        "lkbench sweep: methods, policies: both empty (allowed: at least one method or outside policy)"
    )


def test_an_interrupted_sweep_writes_sweep_json_with_the_states_so_far(tmp_path):
    from lkbench.sweep import run_sweep, sweep_from_dict

    class InterruptedBackend:
        def submit(self, task):
            return task.folder

        def wait(self, handles, timeout_s):
            raise KeyboardInterrupt

    spec = sweep_from_dict(
        {"methods": ["pid"], "scenarios": ["straight-clear"], "seeds": [0, 1], "out": str(tmp_path), "compare": False},
        "test",
    )
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, show=False, backend=InterruptedBackend())
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert record["state"] == "interrupted" and record["outcomes"] == []
    assert [Path(f).name for f in record["unfinished"]] == ["straight-clear__pid__seed0", "straight-clear__pid__seed1"]


def test_a_sweep_compares_its_runs_as_its_spec_asks_called_from_python_as_from_the_command_line(tmp_path, capsys):
    from lkbench.sweep import run_sweep, sweep_from_dict

    fields = {"methods": ["pid"], "scenarios": ["straight-clear"], "seeds": [0], "trials": 1, "out": str(tmp_path)}
    outcomes = run_sweep(sweep_from_dict(fields, "test"), show=False)
    assert [o.state for o in outcomes] == ["done"] and outcomes.comparison_problem is None
    assert outcomes.comparison == tmp_path / "comparison" / "summary.md" and outcomes.comparison.is_file()
    again = run_sweep(sweep_from_dict({**fields, "compare": False}, "test"), show=False)
    assert [o.state for o in again] == ["skipped"] and again.comparison is None
    command = ["sweep", "--methods", "pid", "--scenarios", "straight-clear", "--seeds", "0", "--out", str(tmp_path)]
    assert main(command) == 0
    assert capsys.readouterr().out.splitlines() == [
        "0 done, 1 skipped, 0 failed, 0 locked of 1 runs",
        f"comparison: {tmp_path / 'comparison' / 'summary.md'}",
    ]


def test_validate_refuses_a_road_too_big_to_preview(write_yaml, capsys):
    arcs = [{"arc": {"radius_m": 50, "angle_deg": 30, "direction": d}} for d in ("left", "right") * 1_000]
    path = write_yaml("huge.yaml", {"name": "huge", "road": {"segments": arcs}})
    assert main(["scenario", "validate", str(path)]) == 2
    _one_error_line(capsys, f"{path}: road.segments: 2000 items (allowed: at most 200)")
    long_road = write_yaml("long.yaml", {"name": "long", "road": {"segments": [{"straight": {"length_m": 5000}}] * 3}})
    assert main(["scenario", "preview", str(long_road), "-o", "x.png"]) == 2
    _one_error_line(capsys, "road.segments: the road is 15000 m long (allowed: <= 10000 m")
    crowded = write_yaml(
        "crowded.yaml",
        {"name": "crowded", "road": {"segments": [{"straight": {"length_m": 900}}]}, "traffic": {"vehicles": 51}},
    )
    assert main(["scenario", "validate", str(crowded)]) == 2
    _one_error_line(capsys, "traffic.vehicles: 51 is out of range (allowed: <= 50)")


@pytest.mark.parametrize(
    "pair, needle",
    [
        ("scenario.traffic.vehicles=-3", "--set: scenario.traffic.vehicles: -3 is out of range (allowed: >= 0)"),
        ("scenario.trafic.vehicles=3", "--set: scenario.trafic: unknown key"),
    ],
)
def test_a_bad_scenario_override_blames_set_not_the_scenario_file(tmp_path, capsys, pair, needle):
    assert main(["run", "--method", "pid", "--seed", "0", "--set", pair, "--out", str(tmp_path / "run")]) == 2
    line = _one_error_line(capsys, needle)
    assert "curved-traffic" not in line and not (tmp_path / "run").exists()


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600)])
def test_atomic_writes_follow_the_umask(tmp_path, umask, mode):
    previous = os.umask(umask)
    try:
        path = write_json(tmp_path / "result.json", {"ok": True})
    finally:
        os.umask(previous)
    assert stat.S_IMODE(path.stat().st_mode) == mode


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["bench", "env", "--seconds", "0"], "lkbench bench: --seconds: 0 (allowed: > 0)"),
        (["bench", "train", "--method", "nope"], "lkbench bench: --method: 'nope' is not a method"),
        (["bench", "train", "--method", "pid"], "lkbench bench: --method: pid does not train"),
        (["bench", "determinism", "--method", "pid"], "lkbench bench: --method: pid does not train"),
        (
            ["drive", "--episodes", "1", "--video", "out.txt"],
            "lkbench drive: --video: out.txt (allowed: a file ending in .mp4)",
        ),
        (
            ["drive", "--episodes", "1", "--video", "/proc/lkbench-no/v.mp4"],
            "lkbench drive: --video: cannot create or write /proc/lkbench-no",
        ),
        (
            ["run", "--method", "pid", "--captioner", "nope"],
            "--captioner: 'nope' is not allowed (allowed: 'template', 'blip' or 'learned')",
        ),
        (["run", "--method", "ppo", "--set", "scenario.=1"], "lkbench run: --set: 'scenario.=1' is not key=value"),
        (["run", "--method", "ppo", "--threads", "0"], f"lkbench run: --threads: 0 (allowed: 1..{os.cpu_count()}"),
        (
            ["run", "--method", "ppo", "--set", "precision=half"],
            "lkbench run: --set precision: 'half' is not allowed (allowed: 'auto', 'fp32' or 'bf16')",
        ),
        (["eval", "nowhere", "--precision", "fp16"], "lkbench eval: --precision: 'fp16' (allowed: fp32, bf16)"),
        (["eval", "nowhere", "--workers", "0"], "lkbench eval: --workers: 0 (allowed: 1.."),
        (["bench", "train", "--threads", "999"], "lkbench bench: --threads: 999 (allowed: 1.."),
        (["bench", "train", "--run", "x"], "lkbench bench: --run: only `bench eval` times a run's model"),
        (["bench", "eval", "--run", "nowhere"], "lkbench bench: nowhere"),
        (["bench", "train", "--device", "tpu"], "lkbench bench: --device: 'tpu' (allowed: cpu, cuda)"),
        (
            ["bench", "train", "--highway-env", "racetrack-v0"],
            "lkbench bench: --highway-env: only `bench env` times a highway-env environment (got `bench train`)",
        ),
        (["bench", "env", "--highway-env", "nope-v0"], "lkbench bench: --highway-env: 'nope-v0' cannot be made: "),
        (
            ["bench", "env", "--highway-env", "CartPole-v1"],
            "lkbench bench: --highway-env: CartPole-v1 is CartPoleEnv, not a highway-env environment (allowed: ",
        ),
    ],
)
def test_other_commands_refuse_bad_input_in_one_line(argv, needle, capsys):
    assert main(argv) == 2
    _one_error_line(capsys, needle)


def test_sweep_on_ray_without_ray_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    assert (
        main(
            [
                "sweep",
                "--methods",
                "pid",
                "--scenarios",
                "straight-clear",
                "--seeds",
                "0",
                "--backend",
                "ray",
                "--out",
                str(tmp_path / "sweep"),
            ]
        )
        == 2
    )
    _one_error_line(capsys, "--backend ray: Ray is not installed (install it with: pip install 'lkbench[ray]')")


def test_an_interrupted_compare_leaves_no_summary_beside_new_tables(runs, tmp_path, monkeypatch):
    from lkbench import compare, plots

    out = tmp_path / "cmp"
    compare.compare([runs / "pid", runs / "ppo"], out)
    assert (out / "summary.md").is_file()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "safety_bars", interrupted)
    with pytest.raises(KeyboardInterrupt):
        compare.compare([runs / "pid", runs / "ppo"], out)
    assert not (out / "summary.md").exists()


def test_a_reader_that_goes_away_gets_no_traceback():
    import subprocess
    import sys

    command = [sys.executable, "-m", "lkbench.cli", "methods"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # before lkbench has printed anything: its first write meets a closed pipe
    _, err = process.communicate(timeout=60)
    assert process.returncode == 0 and b"Traceback" not in err, err.decode()


def test_light_commands_and_helps_load_no_torch_nor_the_other_commands_modules():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from lkbench.cli import main\n"
        "assert main(['scenarios']) == 0 and main(['methods']) == 0\n"
        "for command in (['scenario', 'validate'], ['methods'], ['run'], ['eval'], ['bench'], ['sweep']):\n"
        "    try:\n"
        "        main([*command, '--help'])\n"
        "    except SystemExit as exited:\n"
        "        assert exited.code == 0\n"
        "loaded = ('torch', 'highway_env', 'lkbench.cli.drive', 'lkbench.cli.results', 'lkbench.cli.captioner')\n"
        "found = [name for name in loaded if name in sys.modules]\n"
        "assert not found, found\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
