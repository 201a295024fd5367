"""``lkbench bench determinism``: whether fp32 updates repeat bit for bit here, and how far they move where
torch's kernels use a lesser instruction set."""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import queue
from typing import Any
from unittest import mock

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.preprocessing import preprocess_obs

from baselines.extractor import FusedExtractor
from baselines.precision import kernel_isa
from lkbench.plan import plan_run
from lkbench.protocol import method_env
from lkbench.scenario import Scenario

__all__ = ["KERNEL_CAPS", "DETERMINISM_BATCH", "bench_determinism"]

KERNEL_CAPS: tuple[tuple[str, str, str, str], ...] = (
    ("AVX512", "avx512", "avx512", "AVX512_CORE"),
    ("AVX2", "avx2", "avx2", "AVX2"),
    ("DEFAULT", "sse41", "default", "SSE41"),
)
"""Instruction sets, best first: the name :func:`baselines.precision.kernel_isa` reports, the CPU
kind it stands for, and the caps that make torch's own kernels (``ATEN_CPU_CAPABILITY``) and oneDNN's
(``ONEDNN_MAX_CPU_ISA``) use no better, as on a CPU that has no better."""
DETERMINISM_BATCH = 64
"""Observations per update of :func:`bench_determinism`: a PPO minibatch before its mirror twins."""


def _fingerprint_updates(space: gym.spaces.Dict, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fused extractor's weights, flat: from seed 0, after the first and after ``steps`` fp32
    updates (fused Adam on one fixed batch, regressed onto fixed random features), on one torch thread."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    extractor = FusedExtractor(space)
    space.seed(0)
    samples = [space.sample() for _ in range(DETERMINISM_BATCH)]
    batch = {key: torch.as_tensor(np.stack([sample[key] for sample in samples])) for key in space.spaces}
    inputs = preprocess_obs(batch, space)
    target = torch.randn(DETERMINISM_BATCH, extractor.features_dim)
    optimiser = torch.optim.Adam(extractor.parameters(), lr=3e-4, fused=True)

    def flat() -> np.ndarray:
        return torch.cat([p.detach().flatten() for p in extractor.parameters()]).numpy().copy()

    weights = [flat()]
    for _ in range(steps):
        loss = ((extractor(inputs) - target) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        weights.append(flat())
    return weights[0], weights[1], weights[-1]


def _fingerprint_side(space: gym.spaces.Dict, steps: int, results: Any) -> None:
    results.put((kernel_isa(), *_fingerprint_updates(space, steps)))


def _capped_updates(space: gym.spaces.Dict, steps: int, aten: str, onednn: str) -> tuple[Any, ...]:
    """The kernels' instruction set and :func:`_fingerprint_updates` in a fresh process whose kernels
    are capped; torch reads the caps once, when it first dispatches, hence the process."""
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    process = context.Process(target=_fingerprint_side, args=(space, steps, results))
    with mock.patch.dict(os.environ, {"ATEN_CPU_CAPABILITY": aten, "ONEDNN_MAX_CPU_ISA": onednn}):
        process.start()  # a spawned process starts with the environment of this moment
    while True:
        try:
            found = results.get(timeout=1.0)
            break
        except queue.Empty:
            if not process.is_alive():
                raise RuntimeError(f"bench determinism: a side's process ended, exit code {process.exitcode}") from None
    process.join()
    return found


def _fingerprint(weights: np.ndarray) -> str:
    """A short hash of the weights' bytes: equal on two machines only where their updates agree to the bit."""
    return hashlib.sha256(weights.tobytes()).hexdigest()[:16]


def bench_determinism(
    scenario: Scenario, method: str = "blip-fuseppo", budget: str = "standard", steps: int = 50
) -> dict:
    """Whether fp32 training repeats bit for bit on this machine, and how far it moves where torch's
    kernels use a lesser instruction set, as they do on a CPU without AVX-512 (or without AVX2).

    Each side runs ``steps`` fp32 updates of the method's fused extractor (the CNN and the fusion
    layer: nearly all of a learner's arithmetic) from seed 0 on one fixed batch: ``here`` twice, then
    once per lesser instruction set (:data:`KERNEL_CAPS`) in a fresh process. ``fingerprint`` (the
    weights' hash after the updates) tells two machines with the same lkbench and torch whether their
    fp32 updates agree to the bit: where it differs, their runs cannot repeat each other.
    ``max_abs_weight_change`` (over all weights, after the first update and after the last) measures
    the updates themselves; ``as_ISA_diff_first`` and ``_last`` are the norm of the weights' difference
    from ``here``'s over the norm of ``here``'s change from the start (0: equal; 1: as far apart as the
    updates moved them).
    """
    plan = plan_run(method, scenario, seed=0, budget=budget)
    env = method_env(plan.method, plan.scenario)
    space = env.observation_space
    env.close()
    here_isa = kernel_isa()
    start, first, last = _fingerprint_updates(space, steps)
    _, first_again, last_again = _fingerprint_updates(space, steps)
    result: dict[str, Any] = {
        "method": method,
        "budget": budget,
        "updates": steps,
        "weights": int(first.size),
        "kernels": here_isa,
        "fingerprint": _fingerprint(last),
        "repeats_bit_for_bit": bool(np.array_equal(last, last_again) and np.array_equal(first, first_again)),
        "max_abs_weight_change_first": float(np.abs(first - start).max()),
        "max_abs_weight_change_last": float(np.abs(last - start).max()),
    }
    names = [name for name, _, _, _ in KERNEL_CAPS]
    lesser = KERNEL_CAPS[names.index(here_isa) + 1 :] if here_isa in names else ()
    for _, kind, aten, onednn in lesser:
        isa, _, capped_first, capped_last = _capped_updates(space, steps, aten, onednn)
        result[f"as_{kind}_kernels"] = isa
        result[f"as_{kind}_fingerprint"] = _fingerprint(capped_last)
        result[f"as_{kind}_diff_first"] = float(np.linalg.norm(capped_first - first) / np.linalg.norm(first - start))
        result[f"as_{kind}_diff_last"] = float(np.linalg.norm(capped_last - last) / np.linalg.norm(last - start))
    return result
