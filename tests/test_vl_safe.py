"""The VL-SAFE-style agent: the gated advantage by hand, GAE by hand, costs, and a training smoke run."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env
from symmetric_env import SymmetricLaneEnv

from baselines.fuse_ppo import policy_kwargs
from baselines.vl_safe import CostCriticPolicy, VLSafePPO, gae, gated_advantage, safety_cost


def test_gated_advantage_matches_a_hand_computation():
    adv_r = np.array([1.0, -1.0])  # norm -> [1, -1]
    adv_c = np.array([3.0, 1.0])  # norm -> [1, -1]
    p = np.array([0.75, 0.25])
    # A = p * n(A_r) - (1 - p) * n(A_c): [0.75 - 0.25, -0.25 + 0.75]
    assert gated_advantage(adv_r, adv_c, p) == pytest.approx([0.5, 0.5], abs=1e-6)
    # With a multiplier of 1: (p n(A_r) - (2 - p) n(A_c)) / 2 = [(0.75 - 1.25) / 2, (-0.25 + 1.75) / 2]
    assert gated_advantage(adv_r, adv_c, p, lagrange=1.0) == pytest.approx([-0.25, 0.75], abs=1e-6)
    # A fully safe scene follows the reward only; a fully unsafe one avoids cost only.
    assert gated_advantage(adv_r, adv_c, np.ones(2)) == pytest.approx([1.0, -1.0], abs=1e-6)
    assert gated_advantage(adv_r, adv_c, np.zeros(2)) == pytest.approx([-1.0, 1.0], abs=1e-6)


def test_gae_by_hand_with_an_episode_boundary():
    rewards = np.array([[1.0], [0.0], [2.0]])
    values = np.array([[0.5], [0.2], [1.0]])
    starts = np.array([[1.0], [0.0], [1.0]])  # a new episode starts at t = 2
    adv, ret = gae(rewards, values, np.array([4.0]), starts, np.array([0.0]), gamma=0.5, lam=0.5)
    d2 = 2.0 + 0.5 * 4.0 - 1.0  # bootstrapped from the last value
    d1 = 0.0 + 0.0 - 0.2  # the next step starts a new episode: no bootstrap
    d0 = 1.0 + 0.5 * 0.2 - 0.5
    assert adv[:, 0] == pytest.approx([d0 + 0.25 * d1, d1, d2])
    assert ret == pytest.approx(adv + values)


def test_safety_cost_events():
    assert safety_cost({"end_reason": None, "lidar_min_m": 5.0}, 2.8) == 0.0
    assert safety_cost({"end_reason": None, "lidar_min_m": 2.5}, 2.8) == 1.0
    assert safety_cost({"end_reason": "collision", "lidar_min_m": 9.0}, 2.8) == 1.0
    assert safety_cost({"end_reason": "duration", "lidar_min_m": 9.0}, 2.8) == 0.0


class SafetyInfo(gym.Wrapper):
    """Adds what the lane-keeping env reports: a safety score, a LiDAR minimum, an end reason."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        x = abs(self.env.unwrapped.x)
        info.update(
            safety_p=float(max(0.0, 1.0 - x)),
            lidar_min_m=3.0 - 2.0 * x,
            end_reason="lane_departure" if terminated else None,
        )
        return obs, reward, terminated, truncated, info


def test_vl_safe_trains_saves_reloads_and_predicts_the_same(tmp_path):
    torch.set_num_threads(1)
    env = make_vec_env(lambda: SafetyInfo(SymmetricLaneEnv(("image", "lidar"))), n_envs=1, seed=0)
    model = VLSafePPO(
        CostCriticPolicy,
        env,
        lagrangian=True,
        cost_limit=0.5,
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        policy_kwargs=policy_kwargs(),
        seed=0,
        device="cpu",
    )
    model.learn(128)
    buffer = model.rollout_buffer
    assert set(np.unique(buffer.costs)) <= {0.0, 1.0} and buffer.costs.sum() > 0
    assert 0.0 <= buffer.safety_p.min() and buffer.safety_p.max() <= 1.0
    assert model.lagrange >= 0.0
    model.save(tmp_path / "vl.zip")
    loaded = VLSafePPO.load(tmp_path / "vl.zip", device="cpu")
    obs = env.reset()
    assert np.allclose(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_vl_safe_refuses_an_env_without_safety_scores():
    env = make_vec_env(lambda: SymmetricLaneEnv(("image", "lidar")), n_envs=1, seed=0)
    model = VLSafePPO(CostCriticPolicy, env, n_steps=16, batch_size=8, policy_kwargs=policy_kwargs(), device="cpu")
    with pytest.raises(ValueError, match="safety_p"):
        model.learn(16)
