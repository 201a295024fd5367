"""The update's FLOP count and rate: known answers on a small policy."""

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO

from baselines.fuse_ppo import policy_kwargs
from lkbench.update_rate import forward_flops_per_sample, matmul_gflops, profile_update, random_batch, time_updates


class _Tiny(gym.Env):
    observation_space = gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (3, 16, 16), np.uint8),
            "lidar": gym.spaces.Box(0.0, 1.0, (10,), np.float32),
        }
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_the_fused_networks_flops_are_counted_layer_by_layer():
    model = PPO("MultiInputPolicy", _Tiny(), n_steps=16, batch_size=8, policy_kwargs=policy_kwargs(), seed=0)
    flops = forward_flops_per_sample(model.policy, random_batch(model.observation_space, 1, 0))
    # Conv 3->32, k3 s2 p1 on 16 x 16: 32 x 8 x 8 outputs of 3 x 3 x 3 multiply-adds each.
    assert flops["features_extractor.extractors.image.0"] == 2 * 32 * 8 * 8 * 27
    # Conv 32->64 on 8 x 8 -> 4 x 4, then 64->64 -> 2 x 2; the LiDAR's Linear(10, 64).
    assert flops["features_extractor.extractors.image.2"] == 2 * 64 * 4 * 4 * 32 * 9
    assert flops["features_extractor.extractors.image.4"] == 2 * 64 * 2 * 2 * 64 * 9
    assert flops["features_extractor.extractors.lidar.0"] == 2 * 10 * 64
    # The fusion: 64 x 2 x 2 image features and 64 LiDAR ones to 128.
    assert flops["features_extractor.fusion.0"] == 2 * (256 + 64) * 128
    assert 0 < time_updates(model, rows=8, updates=2) < 5.0


def test_a_matrix_multiply_reaches_a_positive_rate():
    assert matmul_gflops(threads=1, size=256, seconds=0.05) > 0.1


def test_the_updates_profile_names_the_convolutions_backward_and_the_optimiser_largest_first():
    model = PPO("MultiInputPolicy", _Tiny(), n_steps=16, batch_size=8, policy_kwargs=policy_kwargs(), seed=0)
    profiled = profile_update(model, rows=8, updates=2, top=40)
    times = list(profiled.values())
    assert len(profiled) == 40 and all(t >= 0 for t in times) and times == sorted(times, reverse=True)
    assert {"aten::convolution_backward", "aten::mkldnn_convolution"} & set(profiled), profiled
    assert any("adam" in op.lower() for op in profiled), profiled
