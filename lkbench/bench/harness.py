"""The timing harness every ``lkbench bench`` measurement uses.

These machines are noisy, so the sides being compared are timed in alternating blocks within one
process (:func:`timed_blocks`), or in repeats whose order flips every other time (:func:`in_turn`),
and reported as ratios beside the absolute figures.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import gymnasium as gym
import torch

__all__ = ["BLOCK_STEPS", "timed_blocks", "timed", "timed_env_step", "in_turn", "ms_per_call", "torch_threads"]

BLOCK_STEPS = 50
"""Calls per block before switching side."""

Side = TypeVar("Side")


def timed_blocks(sides: dict[str, Callable[[], float]], seconds: float) -> dict[str, float]:
    """Mean seconds per call of each side; every call returns the time of its own measured part.

    Sides run in alternating blocks of BLOCK_STEPS calls until each has spent ``seconds``, so that
    a slow spell of the machine falls on all of them alike.
    """
    spent = {name: 0.0 for name in sides}
    calls = {name: 0 for name in sides}
    while min(spent.values()) < seconds:
        for name, call in sides.items():
            for _ in range(BLOCK_STEPS):
                spent[name] += call()
            calls[name] += BLOCK_STEPS
    return {name: spent[name] / calls[name] for name in sides}


def timed(fn: Callable[[], object]) -> Callable[[], float]:
    """``fn`` as a side of :func:`timed_blocks`: each call returns its wall time."""

    def call() -> float:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    return call


def timed_env_step(env: gym.Env, act: Callable[[], Any]) -> Callable[[], float]:
    """A side of :func:`timed_blocks` that steps ``env`` with ``act()``'s action: each call returns the time
    of ``env.step`` alone (the driver's own time outside) and resets the env at an episode's end, untimed."""

    def call() -> float:
        action = act()
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed = time.perf_counter() - start
        if terminated or truncated:
            env.reset()
        return elapsed

    return call


def in_turn(sides: Sequence[Side], repeat: int) -> list[Side]:
    """The order of the sides in repeat ``repeat``: flipped every other time, so that a machine that drifts
    does not favour the side that always runs first."""
    return list(sides) if repeat % 2 == 0 else list(reversed(sides))


def ms_per_call(call: Callable[[int], object], calls: int) -> float:
    """Mean ms of ``call(i)`` over ``calls`` calls in a row, ``i`` counting from 0."""
    start = time.perf_counter()
    for i in range(calls):
        call(i)
    return 1e3 * (time.perf_counter() - start) / calls


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch on ``threads`` threads inside the block, its previous count restored after it."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
