"""Importing lkbench registers its environment with gymnasium, and stays light."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter at the repository root (so lkbench is this checkout's)."""
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_importing_lkbench_registers_its_environment_without_loading_heavy_packages():
    done = run_python(
        "import sys, gymnasium, lkbench\n"
        "assert lkbench.ENV_ID in gymnasium.registry, sorted(gymnasium.registry)[-5:]\n"
        "heavy = [m for m in ('torch', 'transformers', 'highway_env', 'lkbench.env') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "env = gymnasium.make('lkbench/LaneKeeping-v0', scenario='straight-clear')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert set(obs) == {'image', 'lidar', 'pid'}\n"
    )
    assert done.returncode == 0, done.stderr


def test_the_module_colon_id_form_needs_no_import():
    done = run_python(
        "import gymnasium\n"
        "env = gymnasium.make('lkbench:lkbench/LaneKeeping-v0', scenario='straight-clear')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert type(env.unwrapped).__module__ == 'lkbench.env'\n"
    )
    assert done.returncode == 0, done.stderr
