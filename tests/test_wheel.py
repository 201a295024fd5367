"""The wheel: built from the project, installed into a fresh virtual environment, run from outside the source tree.

It holds every module, the shipped scenarios, the learned captioner's weights and the shipped agents;
installed, it lists the scenarios and the agents, drives a scenario by name, captions with the shipped
weights, acts with a shipped agent and validates a user's scenario that extends a shipped one by name.
The fresh environment sees this one's dependencies through a ``.pth`` line naming this environment's
site-packages (the ``.pth`` files there, this environment's editable install of lkbench among them, are not
read that way), so nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BUILT_FROM = ("pyproject.toml", "README.md", "LICENSE", "lkbench", "baselines", "scenarios")
"""What the build reads (pyproject.toml's packages, package-dir, readme and license)."""
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["version"]

CAPTION = """
import json
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import load_scenario
from lkbench.semantic.captioners import with_captioner
from lkbench.semantic.channel import semantic_sensors
from lkbench.sensors.suite import default_sensors

scenario = with_captioner(load_scenario("night-rain"), "learned")
semantic = semantic_sensors(scenario)
_, info = LaneKeepingEnv(scenario, sensors=default_sensors(scenario) + semantic).reset(seed=0)
print(json.dumps({"caption": info["caption"], "weights": str(semantic[0].captioner.folder)}))
"""
"""A learned caption of a camera frame: the scenario asks for ``semantic.captioner: learned``, the shipped weights."""

ACT = """
import json
from lkbench.shipped_agents import AGENTS_DIR, load_agent

policy = load_agent("ppo-seed4")
action, _ = policy.predict(policy.observation_space.sample(), deterministic=True)
print(json.dumps({"folder": str(AGENTS_DIR), "action": action.tolist()}))
"""
"""A shipped agent's action on an observation of its space, from the installed weights."""


def _run(command: list[str], cwd: Path, env: dict[str, str] | None = None) -> str:
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _site_packages(python: Path, cwd: Path, env: dict[str, str] | None = None) -> Path:
    """Where ``python`` installs pure-Python packages."""
    asked = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    return Path(_run([str(python), "-c", asked], cwd, env).strip())


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # Built from a copy, so setuptools' build/ and lkbench.egg-info never land in the checkout, and
    # no stale build/lib of an earlier build (deleted modules) can slip into the wheel.
    source = tmp_path_factory.mktemp("source")
    for name in BUILT_FROM:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(ROOT / name, source / name)
    dist = tmp_path_factory.mktemp("dist")
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index"]
    _run([*pip_wheel, "--wheel-dir", str(dist), str(source)], cwd=source)
    (built,) = dist.glob("lkbench-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel installed (no dependencies: they are this environment's)."""
    venv = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=venv)
    python = venv / "bin" / "python"
    ours = dict.fromkeys(sysconfig.get_paths()[kind] for kind in ("purelib", "platlib"))  # one folder, or two
    lines = "".join(f"{path}\n" for path in ours)
    (_site_packages(python, venv) / "dependencies.pth").write_text(lines, encoding="utf-8")
    # pip is this environment's too; it leaves this environment's lkbench alone ("outside environment").
    _run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "--force-reinstall", str(wheel)], cwd=venv)
    return venv


def test_wheel_holds_every_module_the_scenarios_the_captioner_weights_and_the_agents(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert wheel.name == f"lkbench-{VERSION}-py3-none-any.whl"
    modules = {
        path.relative_to(ROOT).as_posix()
        for package in ("lkbench", "baselines")
        for path in (ROOT / package).rglob("*.py")
        if "__pycache__" not in path.parts
    }
    assert {"lkbench/__init__.py", "baselines/__init__.py"} <= modules  # the source was found
    assert modules - names == set(), "modules missing from the wheel: list their package in pyproject.toml"
    scenarios = {f"lkbench/scenarios/{path.name}" for path in (ROOT / "scenarios").glob("*.yaml")}
    assert "lkbench/scenarios/curved-traffic.yaml" in scenarios and scenarios <= names
    weights = {f"lkbench/semantic/learned_captioner/{name}" for name in ("card.json", "weights.pt")}
    assert weights | {"lkbench/py.typed"} <= names
    agents = {f"lkbench/agents/{path.name}" for path in (ROOT / "lkbench" / "agents").glob("*.*")}
    assert "lkbench/agents/blip-fuseppo-seed4.pt" in agents and len(agents) == 12 and agents <= names
    shipped = {name.split("/")[0] for name in names}
    assert shipped == {"lkbench", "baselines", f"lkbench-{VERSION}.dist-info"}


def test_installed_wheel_runs_outside_the_source_tree(installed, tmp_path):
    # Run in a folder outside the source tree, with nothing of it put on sys.path.
    cwd, env = tmp_path, {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    assert ROOT not in cwd.resolve().parents
    python, lkbench = installed / "bin" / "python", installed / "bin" / "lkbench"
    site = _site_packages(python, cwd, env)

    where = "import json, lkbench, lkbench.scenario as s; print(json.dumps([lkbench.__file__, str(s.SCENARIO_DIR)]))"
    module, scenario_dir = json.loads(_run([str(python), "-c", where], cwd, env))
    assert Path(module) == site / "lkbench" / "__init__.py"
    assert Path(scenario_dir) == site / "lkbench" / "scenarios"
    version = _run([str(python), "-c", "import lkbench; print(lkbench.__version__)"], cwd, env).strip()
    assert version == VERSION

    listed = _run([str(lkbench), "scenarios"], cwd, env)
    assert {line.split()[0] for line in listed.splitlines()} >= {"curved-traffic", "night-rain", "paper"}

    drive = [str(lkbench), "drive", "--controller", "pid", "--scenario", "curved-traffic", "--episodes", "1"]
    metrics = json.loads(_run([*drive, "--seed", "0", "--json"], cwd, env))
    assert metrics["episodes"] == 1 and metrics["steps"] > 0 and 0.0 <= metrics["rmse_m"] < 1.0

    captioned = json.loads(_run([str(python), "-c", CAPTION], cwd, env))
    assert Path(captioned["weights"]) == site / "lkbench" / "semantic" / "learned_captioner"
    assert captioned["caption"].endswith(".") and "lane" in captioned["caption"]

    catalogue = json.loads(_run([str(lkbench), "agents", "--json"], cwd, env))
    assert Path(catalogue["folder"]) == site / "lkbench" / "agents"
    assert {agent["name"] for agent in catalogue["agents"]} >= {"blip-fuseppo-seed4", "ppo-seed4", "vl-safe-seed4"}
    acted = json.loads(_run([str(python), "-c", ACT], cwd, env))
    assert Path(acted["folder"]) == site / "lkbench" / "agents" and len(acted["action"]) == 2
    assert list(cwd.iterdir()) == []  # nothing written where it was run

    # A user's own scenario, in their folder, building on a shipped one by name.
    own = tmp_path / "own"
    own.mkdir()
    (own / "foggy.yaml").write_text("name: foggy\nextends: curved-traffic\nconditions: {weather: fog}\n")
    validated = _run([str(lkbench), "scenario", "validate", str(own / "foggy.yaml")], cwd, env)
    assert "ok (foggy, 411 m, 2 lanes, 8 vehicles)" in validated
