"""MirrorPPO: the augmented buffer, plain-PPO equivalence, gradient steps, save/load, seeding, real env."""

import time

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import DummyVecEnv
from symmetric_env import SymmetricLaneEnv, observation_of

from baselines.augmentation import mirror_action, mirror_observation
from baselines.extractor import FusedExtractor
from baselines.fuse_ppo import PAPER_PPO_SETTINGS, MirroredDictRolloutBuffer, MirrorPPO, policy_kwargs
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import scenario_from_dict

th.set_num_threads(1)

TINY = {"n_steps": 32, "batch_size": 16, "n_epochs": 2}


def make_model(mirror: bool = True, n_envs: int = 1, seed: int = 0, cls=MirrorPPO, **kwargs):
    env = DummyVecEnv([SymmetricLaneEnv for _ in range(n_envs)])
    extra = {"mirror": mirror} if cls is MirrorPPO else {}
    return cls("MultiInputPolicy", env, policy_kwargs=policy_kwargs(), seed=seed, **extra, **{**TINY, **kwargs})


def collect_one_rollout(model) -> MirroredDictRolloutBuffer:
    """One rollout (and its twins) without the update that ``learn`` would run next."""
    _, callback = model._setup_learn(total_timesteps=model.n_steps * model.n_envs)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer


def test_paper_settings_and_network():
    assert PAPER_PPO_SETTINGS == {
        "learning_rate": 3e-4,
        "n_steps": 2048,
        "batch_size": 64,
        "n_epochs": 10,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "target_kl": None,
    }
    kwargs = policy_kwargs(ignored_keys=("semantic_mirror", "speed"))
    assert kwargs["features_extractor_class"] is FusedExtractor
    assert kwargs["net_arch"] == {"pi": [64, 64], "vf": [64, 64]}
    assert kwargs["features_extractor_kwargs"] == {"ignored_keys": ("semantic_mirror", "speed")}


def test_the_buffer_holds_exactly_mirrored_twins_scored_by_the_policy():
    model = make_model(n_envs=2)
    buffer = collect_one_rollout(model)
    n = model.n_steps
    assert buffer.has_twins and buffer.buffer_size == 2 * n and buffer.actions.shape == (2 * n, 2, 2)
    for key, obs in buffer.observations.items():
        assert obs.shape[:2] == (2 * n, 2), key
        twin = mirror_observation(
            {k: v[:n].reshape(2 * n, *v.shape[2:]) for k, v in buffer.observations.items()}, batch=True
        )
        assert twin[key].reshape(obs[n:].shape).tobytes() == obs[n:].tobytes(), key
    np.testing.assert_array_equal(buffer.actions[n:], mirror_action(buffer.actions[:n]))
    np.testing.assert_array_equal(buffer.advantages[n:], buffer.advantages[:n])
    np.testing.assert_array_equal(buffer.returns[n:], buffer.returns[:n])

    flat = {key: obs.reshape(4 * n, *obs.shape[2:]) for key, obs in buffer.observations.items()}
    with th.no_grad():
        values, log_probs, _ = model.policy.evaluate_actions(
            obs_as_tensor(flat, model.device), th.as_tensor(buffer.actions.reshape(4 * n, 2))
        )
    # Twins and originals alike: the stored old log-prob and value are the current policy's (ratio starts at 1).
    np.testing.assert_allclose(buffer.log_probs.reshape(-1), log_probs.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(buffer.values.reshape(-1), values.flatten().numpy(), rtol=0, atol=1e-5)
    assert not np.allclose(buffer.log_probs[n:], buffer.log_probs[:n])  # the twins were scored, not copied

    batches = list(buffer.get(model.batch_size))
    assert len(batches) == 2 * n * 2 // model.batch_size and all(len(b.actions) == model.batch_size for b in batches)


def test_twins_can_only_be_added_once_to_a_fresh_rollout():
    model = make_model()
    buffer = collect_one_rollout(model)
    with pytest.raises(RuntimeError, match="not yet mirrored"):
        buffer.add_mirrored_twins(model.policy)
    buffer.reset()
    assert buffer.buffer_size == model.n_steps and not buffer.has_twins


def count_gradient_steps(model) -> int:
    steps = 0
    step = model.policy.optimizer.step

    def counting_step(*args, **kwargs):
        nonlocal steps
        steps += 1
        return step(*args, **kwargs)

    model.policy.optimizer.step = counting_step
    model.learn(total_timesteps=model.n_steps)
    return steps


def test_mirroring_doubles_the_gradient_steps_per_epoch():
    per_epoch = TINY["n_steps"] // TINY["batch_size"]
    assert count_gradient_steps(make_model(mirror=False)) == TINY["n_epochs"] * per_epoch
    assert count_gradient_steps(make_model(mirror=True)) == TINY["n_epochs"] * 2 * per_epoch


def test_without_mirror_it_is_plain_ppo():
    # Built and trained one after the other: SB3 seeds the global RNGs when a model is built.
    plain = make_model(cls=PPO).learn(total_timesteps=64)
    unmirrored = make_model(mirror=False).learn(total_timesteps=64)
    assert type(unmirrored.rollout_buffer) is DictRolloutBuffer
    for (name, a), b in zip(plain.policy.state_dict().items(), unmirrored.policy.state_dict().values()):
        assert th.equal(a, b), name
    mirrored = make_model(mirror=True).learn(total_timesteps=64)
    assert not th.equal(mirrored.policy.action_net.weight, plain.policy.action_net.weight)


def test_same_seed_gives_the_same_first_actions():
    first = [collect_one_rollout(make_model(seed=3)).actions[: TINY["n_steps"]] for _ in range(2)]
    np.testing.assert_array_equal(first[0], first[1])
    other = collect_one_rollout(make_model(seed=4)).actions[: TINY["n_steps"]]
    assert not np.array_equal(first[0], other)


def test_trains_saves_reloads_and_predicts_the_same(tmp_path):
    model = make_model().learn(total_timesteps=64)
    model.save(tmp_path / "model.zip")
    loaded = MirrorPPO.load(tmp_path / "model.zip", env=DummyVecEnv([SymmetricLaneEnv]))
    assert loaded.mirror and isinstance(loaded.rollout_buffer, MirroredDictRolloutBuffer)
    assert loaded.policy.features_extractor.branches == ("image", "lidar", "pid", "semantic")
    obs = {key: np.stack([observation_of(x)[key] for x in (-0.6, 0.0, 0.3)]) for key in observation_of(0.0)}
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.learn(total_timesteps=32)  # and keeps training


def test_mirror_needs_mirrorable_spaces():
    class BoxEnv(SymmetricLaneEnv):
        def __init__(self):
            super().__init__()
            self.observation_space = spaces.Box(0, 1, (3,), dtype=np.float32)

    with pytest.raises(ValueError, match="needs a Dict observation space"):
        MirrorPPO("MlpPolicy", BoxEnv(), **TINY)
    with pytest.raises(ValueError, match="must subclass MirroredDictRolloutBuffer"):
        MirrorPPO("MultiInputPolicy", SymmetricLaneEnv(), rollout_buffer_class=DictRolloutBuffer, **TINY)
    no_mirror_tokens = MirrorPPO("MultiInputPolicy", SymmetricLaneEnv(("lidar", "semantic")), **TINY)
    with pytest.raises(ValueError, match="no 'semantic_mirror'"):
        no_mirror_tokens.learn(total_timesteps=32)


def test_real_environment_smoke(tmp_path):
    scenario = scenario_from_dict(
        {
            "name": "tiny-straight",
            "road": {"segments": [{"straight": {"length_m": 150}}]},
            "camera": {"width_px": 32, "height_px": 32},
            "lidar": {"beams": 16},
            "episode": {"duration_s": 10},
        }
    )
    env = LaneKeepingEnv(scenario)
    model = MirrorPPO("MultiInputPolicy", env, policy_kwargs=policy_kwargs(), n_steps=128, batch_size=32, seed=0)
    assert model.policy.features_extractor.branches == ("image", "lidar", "pid")
    start = time.perf_counter()
    model.learn(total_timesteps=256)
    elapsed_s = time.perf_counter() - start
    print(f"real-env MirrorPPO: 256 steps in {elapsed_s:.1f} s ({256 / elapsed_s:.0f} steps/s)")
    model.save(tmp_path / "real.zip")
    loaded = MirrorPPO.load(tmp_path / "real.zip")
    obs, _ = LaneKeepingEnv(scenario).reset(seed=1)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
