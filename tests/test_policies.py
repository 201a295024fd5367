"""Outside policies: what a SPEC loads as, how it is driven, and every refusal naming what is wrong."""

import hashlib
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from baselines.agents import sensors_for
from baselines.classical import LaneKeepingAssistant
from baselines.registry import OBSERVATION_KEYS, outside_method
from lkbench.env import LaneKeepingEnv
from lkbench.policies import (
    DEFAULT_OBSERVATION,
    default_name,
    load_outside_policy,
    observation_keys,
    parse_observation,
)
from lkbench.protocol import method_env, outside_driver
from lkbench.run_folder import RunInputError
from lkbench.scenario import scenario_from_dict
from lkbench.sensors.suite import default_sensors, observation_space

TINY = scenario_from_dict(
    {
        "name": "tiny",
        "road": {"segments": [{"straight": {"length_m": 60}}]},
        "episode": {"duration_s": 3.0},
        "lidar": {"beams": 30},
        "camera": {"width_px": 32, "height_px": 32},
    }
)
LIDAR_PID = outside_method("lidar-pid", ("lidar", "pid"), "test")


def _sha256(path) -> str:
    """A file's SHA-256 in hex, read whole (the record's hash, by another route than lkbench's)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _saved(tmp_path, cls, name="model", **kwargs):
    """An untrained ``cls`` on TINY's LiDAR + PID observation, saved; its path."""
    env = DummyVecEnv([lambda: method_env(LIDAR_PID, TINY)])
    model = cls("MultiInputPolicy", env, device="cpu", seed=0, **kwargs)
    model.save(tmp_path / f"{name}.zip")
    return tmp_path / f"{name}.zip"


@pytest.fixture
def module(tmp_path, monkeypatch):
    """Write ``NAME.py`` into a folder on sys.path; returns its ``NAME:`` prefix for a SPEC."""
    monkeypatch.syspath_prepend(str(tmp_path))

    def write(name: str, source: str) -> str:
        (tmp_path / f"{name}.py").write_text(source)
        sys.modules.pop(name, None)
        return f"{name}:"

    return write


def test_the_keys_are_the_sensors_lkbench_makes():
    made = observation_space(sensors_for(TINY, OBSERVATION_KEYS))
    assert set(made.spaces) >= set(OBSERVATION_KEYS)
    assert tuple(observation_space(default_sensors(TINY)).spaces) == DEFAULT_OBSERVATION
    assert observation_keys(made) == OBSERVATION_KEYS
    assert observation_keys(gym.spaces.Box(0, 1, (3,))) is None
    assert (
        observation_keys(gym.spaces.Dict({"lidar": gym.spaces.Box(0, 1, (3,)), "radar": gym.spaces.Box(0, 1, (3,))}))
        is None
    )


@pytest.mark.parametrize(
    "text, keys",
    [("pid,lidar", ("lidar", "pid")), ("image, lidar,image", ("image", "lidar")), ("none", ())],
)
def test_observation_option(text, keys):
    assert parse_observation(text) == keys


@pytest.mark.parametrize("text", ["radar", "", "lidar,,sonar"])
def test_observation_option_refuses_unknown_keys(text):
    with pytest.raises(RunInputError, match=r"--observation: .* \(allowed: comma-separated keys of image, lidar"):
        parse_observation(text)


def test_the_algorithm_is_read_from_the_file_where_it_says(tmp_path):
    ppo = load_outside_policy(str(_saved(tmp_path, PPO, "ppo", n_steps=16, batch_size=16)))
    assert ppo.record["algo"] == "stable_baselines3:PPO" and ppo.drive == "predict"
    assert ppo.observation == ("lidar", "pid") and ppo.record["sha256"] == _sha256(tmp_path / "ppo.zip")
    sac = load_outside_policy(str(_saved(tmp_path, SAC, "sac", buffer_size=100)))
    assert sac.record["algo"] == "stable_baselines3:SAC" and isinstance(sac.policy, SAC)
    a2c = _saved(tmp_path, A2C, "a2c")
    # A2C saves PPO's actor-critic policy without PPO's clip range: the file does not say which it is.
    with pytest.raises(RunInputError, match=r"does not say which algorithm saved it .* \(allowed: --algo a2c, ddpg"):
        load_outside_policy(str(a2c))
    for algo in ("a2c", "A2C", "stable_baselines3:A2C"):
        assert isinstance(load_outside_policy(str(a2c), algo=algo).policy, A2C)
    with pytest.raises(RunInputError, match=r"--algo: 'a2c2' \(allowed: a2c, ddpg, dqn, ppo, sac, td3, or package"):
        load_outside_policy(str(a2c), algo="a2c2")
    assert default_name(str(a2c)) == f"policy:{tmp_path.name}-a2c"
    assert default_name("mypackage.agents:make") == "policy:agents.make"


def test_a_model_of_other_spaces_is_refused_naming_both(tmp_path):
    policy = load_outside_policy(str(_saved(tmp_path, PPO, n_steps=16, batch_size=16)))
    wider = TINY.model_copy(update={"lidar": TINY.lidar.model_copy(update={"beams": 60})})
    with pytest.raises(RunInputError) as refused:
        outside_driver(policy, policy.method("mine"), wider)
    message = str(refused.value)
    assert "its observation space Dict('lidar': Box(0.0, 1.0, (30,), float32)" in message
    assert "is not scenario tiny's Dict('lidar': Box(0.0, 1.0, (60,), float32)" in message


def test_vecnormalize_statistics_must_be_the_models(tmp_path):
    path = _saved(tmp_path, PPO, n_steps=16, batch_size=16)
    stats = VecNormalize(
        DummyVecEnv([lambda: method_env(outside_method("l", ("lidar",), "t"), TINY)]), norm_reward=False
    )
    stats.save(tmp_path / "other.pkl")
    with pytest.raises(RunInputError, match=r"--vecnormalize .*other.pkl: statistics of the observation space Dict"):
        load_outside_policy(str(path), vecnormalize=tmp_path / "other.pkl")
    (tmp_path / "garbage.pkl").write_bytes(b"not a pickle")
    with pytest.raises(RunInputError, match=r"garbage.pkl: not a readable VecNormalize statistics file"):
        load_outside_policy(str(path), vecnormalize=tmp_path / "garbage.pkl")


def test_what_a_factory_returns_says_how_it_is_driven(module):
    prefix = module(
        "made_policies",
        "import numpy as np\n"
        "class Batched:\n"
        "    def predict(self, obs, deterministic=True):\n"
        "        return np.zeros((len(obs['lidar']), 2), np.float32)\n"
        "def batched():\n    return Batched()\n"
        "def function():\n    return lambda obs: np.zeros(2, np.float32)\n"
        "def controller():\n    return lambda obs, env: np.zeros(2, np.float32)\n"
        "def three():\n    return lambda obs, env, other: np.zeros(2)\n"
        "def nothing():\n    return 42\n"
        "def broken():\n    raise RuntimeError('no weights here')\n",
    )
    drives = {name: load_outside_policy(prefix + name).drive for name in ("batched", "function", "controller")}
    assert drives == {"batched": "predict", "function": "function", "controller": "controller"}
    assert load_outside_policy("baselines.classical:LaneKeepingAssistant").drive == "controller"
    function = load_outside_policy(prefix + "function")
    assert function.observation == DEFAULT_OBSERVATION and function.record["kind"] == "factory"
    assert function.record["sha256"] == _sha256(function.record["file"])
    assert load_outside_policy(prefix + "function", observation=("lidar",)).observation == ("lidar",)
    for name, message in [
        ("three", r"takes 3 positional arguments \(allowed: obs, or obs and env\)"),
        ("nothing", r"returned a int, which has no predict\(\) and is not callable"),
        ("broken", r"the factory raised RuntimeError: no weights here"),
        ("missing", r"module made_policies has no 'missing'"),
    ]:
        with pytest.raises(RunInputError, match=message):
            load_outside_policy(prefix + name)
    with pytest.raises(RunInputError, match=r"--observation none: .* has predict\(\), which needs observations"):
        load_outside_policy(prefix + "batched", observation=())


@pytest.mark.parametrize(
    "spec, message",
    [
        ("nowhere/model.zip", r"--policy: nowhere/model.zip: no such file \(allowed: a stable-baselines3 model"),
        ("no_such_package.policy:make", r"no_such_package.policy does not import \(ModuleNotFoundError"),
        ("policy", r"--policy: policy: neither a file nor package.module:factory"),
    ],
)
def test_a_spec_that_is_not_there_says_so(spec, message):
    with pytest.raises(RunInputError, match=message):
        load_outside_policy(spec)


def test_options_of_the_other_kind_of_spec_are_refused(tmp_path):
    with pytest.raises(RunInputError, match=r"--algo, --vecnormalize: only for a model file"):
        load_outside_policy("baselines.classical:LaneKeepingAssistant", algo="ppo", vecnormalize=tmp_path / "x")
    with pytest.raises(RunInputError, match=r"--observation: only for a module:factory policy"):
        load_outside_policy(str(_saved(tmp_path, PPO, n_steps=16, batch_size=16)), observation=("lidar",))


def test_the_drivers_check_every_action(module):
    prefix = module(
        "bad_actions",
        "import numpy as np\n"
        "class One:\n"
        "    def predict(self, obs, deterministic=True):\n"
        "        return np.zeros(2), None\n"
        "def one():\n    return One()\n"
        "def nan():\n    return lambda obs: np.array([np.nan, 0.0])\n",
    )
    env = LaneKeepingEnv(TINY)
    obs, _ = env.reset(seed=0)
    batch = {key: np.stack([value] * 4) for key, value in obs.items()}
    with pytest.raises(RunInputError, match=r"returned float64 of shape \(2,\) for a batch of 4 observations"):
        load_outside_policy(prefix + "one").driver(env.action_space).predict(batch)
    with pytest.raises(RunInputError, match=r"returned NaN for an observation \(allowed: finite"):
        load_outside_policy(prefix + "nan").driver(env.action_space)(obs, env)
    pid = load_outside_policy("baselines.classical:LaneKeepingAssistant").driver(env.action_space)
    assert np.array_equal(pid(obs, env), LaneKeepingAssistant()(obs, env))
