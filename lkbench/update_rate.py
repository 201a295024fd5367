"""How fast a learner's update runs against what the CPU reaches.

The fused network's arithmetic is counted from its layers (convolutions and linear layers: 2 FLOP a
multiply-add), a minibatch update (forward, backward, gradient clipping, Adam) of a stable-baselines3
actor-critic policy is timed on random observations of its space, and a large fp32 matrix multiply on
the same threads says what rate the CPU's kernels reach. ``update_gflops / matmul_gflops`` is then the
share of the reachable rate the update gets.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.profiler import ProfilerActivity, profile

__all__ = ["forward_flops_per_sample", "matmul_gflops", "random_batch", "time_updates", "profile_update"]


def _layers(module: nn.Module) -> list[nn.Module]:
    return [layer for layer in module.modules() if isinstance(layer, (nn.Conv2d, nn.Linear))]


def forward_flops_per_sample(policy: Any, observation: dict[str, torch.Tensor]) -> dict[str, float]:
    """FLOPs of one sample's forward through every convolution and linear layer of ``policy``, by layer
    name, measured on a batch-1 ``observation`` of its space (as the environment gives it)."""
    counts: dict[str, float] = {}
    names = {layer: name for name, layer in policy.named_modules()}
    hooks = []

    def count(layer: nn.Module, _inputs: Any, output: torch.Tensor) -> None:
        if isinstance(layer, nn.Conv2d):
            per_output = layer.in_channels // layer.groups * layer.kernel_size[0] * layer.kernel_size[1]
            counts[names[layer]] = 2.0 * per_output * output[0].numel()
        elif isinstance(layer, nn.Linear):
            in_features, out_features = int(layer.in_features), int(layer.out_features)
            counts[names[layer]] = 2.0 * in_features * out_features * (output[0].numel() // out_features)

    for layer in _layers(policy):
        hooks.append(layer.register_forward_hook(count))
    try:
        with torch.no_grad():
            policy.evaluate_actions(observation, torch.zeros(1, *policy.action_space.shape))
    finally:
        for hook in hooks:
            hook.remove()
    return counts


def matmul_gflops(threads: int, size: int = 2048, seconds: float = 1.0) -> float:
    """GFLOP/s of a ``size`` x ``size`` fp32 matrix multiply on ``threads`` torch threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = torch.randn(size, size), torch.randn(size, size)
        a @ b  # warm-up: the first call picks and prepares the kernel
        calls, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds:
            a @ b
            calls += 1
        return 2.0 * size**3 * calls / (time.perf_counter() - started) / 1e9
    finally:
        torch.set_num_threads(before)


def random_batch(space: spaces.Dict, rows: int, seed: int) -> dict[str, torch.Tensor]:
    """``rows`` random observations of ``space`` as tensors of its dtypes (a learner's rollout buffer's)."""
    rng = np.random.default_rng(seed)
    batch = {}
    for key, box in space.spaces.items():
        assert isinstance(box, spaces.Box)
        low, high = np.maximum(box.low, -10.0), np.minimum(box.high, 10.0 if box.dtype != np.uint8 else 255)
        values = rng.uniform(low, high, size=(rows, *box.shape))
        batch[key] = torch.as_tensor(values.astype(box.dtype))
    return batch


def _updater(model: Any, rows: int, seed: int) -> Callable[[], None]:
    """One minibatch update of ``model``'s policy on fixed random observations, as a call."""
    policy = model.policy
    policy.set_training_mode(True)
    observations = random_batch(model.observation_space, rows, seed)
    actions = torch.as_tensor(np.random.default_rng(seed).uniform(-1, 1, (rows, *model.action_space.shape))).float()

    def update() -> None:
        values, log_prob, entropy = policy.evaluate_actions(observations, actions)
        loss = -log_prob.mean() + values.pow(2).mean() - 0.0 * entropy.mean()
        policy.optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
        policy.optimizer.step()

    return update


def time_updates(model: Any, rows: int, updates: int, seed: int = 0) -> float:
    """Seconds of one minibatch update of ``model``'s policy (PPO's: forward of ``rows`` observations,
    value and log-probability loss, backward, gradient clipping, the optimiser's step), the median over
    ``updates`` after one warm-up update."""
    update = _updater(model, rows, seed)
    times = []
    for _ in range(updates + 1):
        started = time.perf_counter()
        update()
        times.append(time.perf_counter() - started)
    return float(np.median(times[1:]))


def profile_update(model: Any, rows: int, updates: int = 5, top: int = 10, seed: int = 0) -> dict[str, float]:
    """Where a minibatch update's time goes: torch's profiler over ``updates`` updates (after a warm-up), the
    ``top`` operators by their own time (their children's excluded), in ms per update, largest first."""
    update = _updater(model, rows, seed)
    update()
    with profile(activities=[ProfilerActivity.CPU]) as profiled:
        for _ in range(updates):
            update()
    ranked = sorted(profiled.key_averages(), key=lambda event: event.self_cpu_time_total, reverse=True)
    return {event.key: event.self_cpu_time_total / 1e3 / updates for event in ranked[:top]}
