"""Method plugins: an entry point of ``lkbench.methods`` adds a method that `methods` lists and `run` trains and
evaluates with its own settings; a broken plugin is reported by name and breaks nothing else.

The example plugin (examples/lkbench-linear) is installed into a test entry-point registry: a
distribution's metadata folder (``*.dist-info``) on sys.path, its entry points read from the
example's own pyproject.toml, as ``pip install`` would write them.
"""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import torch
import yaml
from stable_baselines3 import PPO

from baselines.registry import ENTRY_POINT_GROUP, METHODS, get_method, plugins
from lkbench.cli import main
from lkbench.sweep import SweepError, sweep_from_dict

EXAMPLE = Path(__file__).parents[1] / "examples" / "lkbench-linear"
TINY = """name: tiny
road:
  segments:
    - straight: {length_m: 60}
traffic: {vehicles: 1}
episode: {duration_s: 3.0}
lidar: {beams: 30}
"""
BROKEN = """from baselines.registry import Learner, LearnerSettings, Method

LEARNER = Learner("l", LearnerSettings, "broken_methods:build", "stable_baselines3:PPO", False)
RADAR = Method("radar", "sees a sensor lkbench has not", ("lidar", "radar"), LEARNER)
UNTRAINED = Method("untrained", "no learner", ("lidar",), None)
"""


def _distribution(site: Path, name: str, entry_points: dict[str, str]) -> None:
    """An installed distribution's metadata: what importlib.metadata reads to find entry points."""
    folder = site / f"{name.replace('-', '_')}-0.1.0.dist-info"
    folder.mkdir(parents=True)
    (folder / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    lines = "".join(f"{key} = {value}\n" for key, value in entry_points.items())
    (folder / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{lines}")


@pytest.fixture
def site(tmp_path, monkeypatch):
    """A site folder on sys.path holding the example plugin's distribution; plugins are looked up afresh."""
    declared = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]["entry-points"][ENTRY_POINT_GROUP]
    folder = tmp_path / "site"
    _distribution(folder, "lkbench-linear", declared)
    monkeypatch.syspath_prepend(str(EXAMPLE))
    monkeypatch.syspath_prepend(str(folder))
    plugins.cache_clear()
    yield folder
    plugins.cache_clear()


@pytest.fixture
def tiny(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    return tmp_path / "tiny.yaml"


def test_the_example_plugin_is_listed_and_known_everywhere(site, capsys):
    assert main(["methods", "--verbose"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in METHODS)
    assert "linear-lidar-pid       PPO with a linear policy" in out and "(plugin: lkbench-linear 0.1.0)" in out
    assert "observes lidar, pid; reward hybrid" in out and "learning_rate=0.0003 n_steps=2048" in out
    assert get_method("linear-lidar-pid").observation == ("lidar", "pid")
    spec = sweep_from_dict(
        {"methods": ["linear-lidar-pid"], "scenarios": ["straight-clear"], "seeds": [0], "out": "x"}, "t"
    )
    assert spec.methods == ["linear-lidar-pid"]
    # A fresh process finds it the same way (as an installed package's would be).
    listed = subprocess.run(
        [sys.executable, "-m", "lkbench.cli", "methods"],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(EXAMPLE), str(Path(__file__).parents[1])])},
    )
    assert listed.returncode == 0 and "linear-lidar-pid" in listed.stdout and listed.stderr == "", listed.stderr


def test_run_trains_and_evaluates_a_plugin_method_with_its_own_settings(site, tiny, tmp_path, capsys):
    torch.set_num_threads(1)
    out = tmp_path / "run"
    argv = ["run", "--method", "linear-lidar-pid", "--scenario", str(tiny), "--steps", "64", "--seed", "2"]
    argv += ["--set", "n_steps=32", "--set", "batch_size=32", "--set", "learning_rate=1e-3", "--trials", "2"]
    assert main([*argv, "--out", str(out), "--json"]) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert result["method"] == "linear-lidar-pid" and result["episodes"] == 2 and result["steps_trained"] == 64
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["family"] == "linear-ppo" and config["observation"] == ["lidar", "pid"]
    settings = config["method_settings"]
    assert settings["learning_rate"] == 1e-3 and settings["n_steps"] == 32 and settings["precision"] == "fp32"
    model = PPO.load(out / "model.zip", device="cpu")
    # Linear: no hidden layer between the 30 LiDAR beams + 1 PID value and the action mean or the value.
    assert len(model.policy.mlp_extractor.policy_net) == 0 and len(model.policy.mlp_extractor.value_net) == 0
    assert tuple(model.policy.action_net.weight.shape) == (2, 31) and model.learning_rate == 1e-3
    assert model.num_timesteps == 64
    again = main(["eval", str(out), "--trials", "2", "--json"])
    assert again == 0 and json.loads(capsys.readouterr().out)["rmse_m"] == result["rmse_m"]
    assert main([*argv, "--set", "n_stepz=8", "--out", str(tmp_path / "bad")]) == 2
    line = capsys.readouterr().err.strip()
    assert "--set n_stepz: unknown key" in line and "log_std_init" in line and "did you mean 'n_steps'" in line


def test_a_broken_plugin_is_reported_by_name_and_the_others_still_load(site, tiny, tmp_path, capsys, monkeypatch):
    later = tmp_path / "later-site"  # after the example's on sys.path: its names are taken by then
    later.mkdir()
    (later / "broken_methods.py").write_text(BROKEN)
    monkeypatch.setattr(sys, "path", [*sys.path, str(later)])
    _distribution(
        later,
        "broken-plugins",
        {
            "missing": "lkbench_no_such_module:METHOD",
            "decoder": "json:JSONDecoder",
            "radar": "broken_methods:RADAR",
            "untrained": "broken_methods:UNTRAINED",
            "misnamed": "lkbench_linear:METHOD",
            "ppo": "lkbench_linear:METHOD",
            "linear-lidar-pid": "lkbench_linear:METHOD",
        },
    )
    plugins.cache_clear()
    assert main(["methods"]) == 0
    captured = capsys.readouterr()
    assert all(name in captured.out for name in [*METHODS, "linear-lidar-pid"])
    errors = dict(line.split(" not loaded: ") for line in captured.err.strip().splitlines())
    where = "from broken-plugins 0.1.0)"
    assert errors == {
        f"lkbench methods: plugin missing (lkbench_no_such_module:METHOD {where}": (
            "ModuleNotFoundError: No module named 'lkbench_no_such_module'"
        ),
        f"lkbench methods: plugin decoder (json:JSONDecoder {where}": (
            "TypeError: loads a JSONDecoder, not a baselines.registry.Method"
        ),
        f"lkbench methods: plugin radar (broken_methods:RADAR {where}": (
            "ValueError: observation ['lidar', 'radar'] (allowed: some of image, lidar, pid, semantic)"
        ),
        f"lkbench methods: plugin untrained (broken_methods:UNTRAINED {where}": (
            "ValueError: its method has no learner (a plugin method trains; `lkbench eval --policy` drives others)"
        ),
        f"lkbench methods: plugin misnamed (lkbench_linear:METHOD {where}": (
            "ValueError: its method is called 'linear-lidar-pid': the entry point's name must be the method's"
        ),
        f"lkbench methods: plugin ppo (lkbench_linear:METHOD {where}": (
            "ValueError: a built-in method has this name (the built-in one is listed)"
        ),
        f"lkbench methods: plugin linear-lidar-pid (lkbench_linear:METHOD {where}": (
            "ValueError: lkbench-linear 0.1.0 already adds a method of this name"
        ),
    }
    assert get_method("ppo") is METHODS["ppo"]
    assert main(["run", "--method", "missing", "--scenario", str(tiny), "--out", str(tmp_path / "run")]) == 2
    line = capsys.readouterr().err.strip()
    assert line.count("\n") == 0 and "lkbench run: --method: 'missing' is a plugin that did not load" in line
    assert "ModuleNotFoundError" in line and not (tmp_path / "run").exists()
    with pytest.raises(SweepError, match=r"methods: .*unknown method\(s\) radar \(allowed: .*linear-lidar-pid"):
        sweep_from_dict({"methods": ["radar"], "scenarios": ["straight-clear"], "seeds": [0], "out": "x"}, "t")
