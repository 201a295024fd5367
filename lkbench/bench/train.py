"""``lkbench bench train``: training steps/s in fp32 and on the fast path, the environment's share of them,
the minibatch update's rate beside a large matrix multiply's, and one ``standard`` run's projected time;
``lkbench bench caps``: training steps/s with the CAPS terms on beside off."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.env_util import make_vec_env

from baselines.precision import resolve_precision
from lkbench.bench.evaluation import bench_eval
from lkbench.bench.harness import in_turn
from lkbench.plan import BUDGETS, RunPlan, plan_run
from lkbench.protocol import EVAL_BATCH, TORCH_THREADS, method_env
from lkbench.scenario import Scenario
from lkbench.update_rate import (
    forward_flops_per_sample,
    matmul_gflops,
    profile_update,
    random_batch,
    time_updates,
)

__all__ = ["bench_train", "bench_caps", "BENCH_CAPS"]

BENCH_CAPS = {"caps_temporal": 0.1, "caps_spatial": 0.1}
"""The CAPS terms ``bench caps`` turns on: the documented example, which ``results/driving-quality`` trains with."""


class _StandInEnv(gym.Env):
    """A zero-cost environment with given spaces: a fixed observation, reward 0, fixed-length episodes."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, episode_steps: int):
        self.observation_space, self.action_space = observation_space, action_space
        self.observation = observation_space.sample()
        self.episode_steps = episode_steps
        self.steps = 0
        self.info = {"offset_m": 0.0, "speed_kmh": 0.0}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return self.observation, dict(self.info)

    def step(self, action):
        self.steps += 1
        return self.observation, 0.0, False, self.steps >= self.episode_steps, dict(self.info)


def _fresh_model(plan: RunPlan, make_env: Callable[[], gym.Env], precision: str, steps: int, **settings: Any):
    """A fresh model of ``plan`` in ``precision`` (and with ``settings``) on one copy of ``make_env``, and its
    vectorised env."""
    resolved = plan.settings.model_copy(update={"precision": precision, **settings})
    vec_env = make_vec_env(make_env, n_envs=1, seed=0)
    return plan.method.build_model(vec_env, resolved, 0, plan.device, None, steps), vec_env


def _learn(
    plan: RunPlan, make_env: Callable[[], gym.Env], precision: str, steps: int, **settings: Any
) -> tuple[float, dict[str, Any]]:
    """Wall seconds of ``model.learn(steps)`` of a fresh model of ``plan`` in ``precision`` (and with
    ``settings``) on ``make_env``, and what its logger holds at the end (the last update's losses)."""
    model, vec_env = _fresh_model(plan, make_env, precision, steps, **settings)
    start = time.perf_counter()
    model.learn(steps)
    elapsed = time.perf_counter() - start
    vec_env.close()
    return elapsed, dict(model.logger.name_to_value)


_Side = tuple[Callable[[], gym.Env], str, dict[str, Any]]
"""One side of a training measurement: the env it learns on, its precision, the settings it changes."""


def _learn_in_turn(
    plan: RunPlan, sides: dict[str, _Side], steps: int, repeats: int
) -> tuple[dict[str, float], dict[str, dict[str, Any]]]:
    """Each side's training steps/s over ``repeats`` fresh models that learn ``steps`` each, the sides in turn
    (:func:`~lkbench.bench.harness.in_turn`), and what each side's last model logged (:func:`_learn`)."""
    elapsed = dict.fromkeys(sides, 0.0)
    logged: dict[str, dict[str, Any]] = {}
    for repeat in range(repeats):
        for side in in_turn(list(sides), repeat):
            make_env, precision, settings = sides[side]
            seconds, logged[side] = _learn(plan, make_env, precision, steps, **settings)
            elapsed[side] += seconds
    return {side: repeats * steps / seconds for side, seconds in elapsed.items()}, logged


def bench_train(
    scenario: Scenario,
    method: str = "blip-fuseppo",
    budget: str = "standard",
    rollouts: int = 1,
    repeats: int = 2,
    threads: int = TORCH_THREADS,
    device: str = "cpu",
) -> dict:
    """Training steps/s of ``method`` in fp32 and on the fast path, and the fast path on a zero-cost env.

    Three sides build the same model with the budget's settings and each learn ``rollouts`` rollouts
    (PPO family) or that many 2,048-step stretches, ``repeats`` times in turn: ``fp32`` and
    ``fast`` (the precision ``auto`` resolves to on ``device``: bf16 on a CPU with native bf16) on
    the real environment, ``floor`` the fast path on a stand-in with identical spaces that costs
    nothing, so ``ratio`` = fast / floor says how much of the training time the environment takes
    (1 = none). ``standard_run_minutes`` projects one ``standard`` run (100,000 steps, then its 100
    evaluation trials with ``threads`` worker processes) from the fast rate and the per-step rate of
    :func:`~lkbench.bench.evaluation.bench_eval` (batched, an untrained model: pessimistic for the
    evaluation's part). The fp32 minibatch update is timed alone too, its rate beside a large matrix
    multiply's (:func:`_update_rate`).
    """
    torch.set_num_threads(threads)
    plan = plan_run(method, scenario, seed=0, budget=budget, device=device, threads=threads)
    fast = resolve_precision("auto", plan.device)
    steps = rollouts * (plan.rollout_steps or 2048)
    real = method_env(plan.method, plan.scenario)
    episode_steps = int(plan.scenario.episode.duration_s * plan.scenario.episode.policy_hz)
    sides: dict[str, _Side] = {
        "fp32": (lambda: method_env(plan.method, plan.scenario), "fp32", {}),
        "fast": (lambda: method_env(plan.method, plan.scenario), fast, {}),
        "floor": (lambda: _StandInEnv(real.observation_space, real.action_space, episode_steps), fast, {}),
    }
    rate, _ = _learn_in_turn(plan, sides, steps, repeats)
    update = _update_rate(plan, real, threads)
    evaluation = bench_eval(scenario, method, 2 * EVAL_BATCH, threads, ("batched",), budget)
    standard = BUDGETS["standard"]
    # Full-length trials (a trained model's mostly are) at the per-step rate measured on an untrained
    # model's short ones, where resets and the workers' start-up weigh more: a pessimistic estimate.
    eval_minutes = standard.eval_trials * episode_steps / evaluation["batched_steps_per_s"] / 60
    return {
        "method": method,
        "budget": budget,
        "camera_px": plan.scenario.camera.width_px,
        "device": plan.device,
        "threads": threads,
        "fast_precision": fast,
        "steps_per_side": repeats * steps,
        "fp32_steps_per_s": rate["fp32"],
        "fast_steps_per_s": rate["fast"],
        "fast_over_fp32": rate["fast"] / rate["fp32"],
        "floor_steps_per_s": rate["floor"],
        "ratio": rate["fast"] / rate["floor"],
        "standard_train_minutes": standard.steps / rate["fast"] / 60,
        "standard_eval_minutes": eval_minutes,
        "standard_run_minutes": standard.steps / rate["fast"] / 60 + eval_minutes,
        **update,
    }


def bench_caps(
    scenario: Scenario,
    method: str = "blip-fuseppo",
    budget: str = "standard",
    rollouts: int = 1,
    repeats: int = 2,
    threads: int = TORCH_THREADS,
    device: str = "cpu",
) -> dict:
    """Training steps/s of ``method`` with the CAPS terms off and on (:data:`BENCH_CAPS`), in fp32 (the
    precision ``results/driving-quality`` trains in) on the real environment: two sides that build the same
    model with the budget's settings and each learn ``rollouts`` rollouts (PPO family) or that many
    2,048-step stretches, ``repeats`` times in turn. ``on_over_off`` is what a run's training time is
    multiplied by; ``off_`` and ``on_standard_train_minutes`` project a ``standard`` run's training. The "on"
    side's last update's CAPS terms (``caps_temporal_loss``, ``caps_spatial_loss``: mean distances between
    actions) show that the terms were computed.
    """
    torch.set_num_threads(threads)
    plan = plan_run(method, scenario, seed=0, budget=budget, device=device, threads=threads)
    steps = rollouts * (plan.rollout_steps or 2048)

    def real_env() -> gym.Env:
        return method_env(plan.method, plan.scenario)

    sides: dict[str, _Side] = {
        "off": (real_env, "fp32", dict.fromkeys(BENCH_CAPS, 0.0)),
        "on": (real_env, "fp32", BENCH_CAPS),
    }
    rate, logged = _learn_in_turn(plan, sides, steps, repeats)
    terms = {
        name: logged["on"].get(f"train/{name}", float("nan")) for name in ("caps_temporal_loss", "caps_spatial_loss")
    }
    return {
        "method": method,
        "budget": budget,
        "camera_px": plan.scenario.camera.width_px,
        "device": plan.device,
        "threads": threads,
        "precision": "fp32",
        **BENCH_CAPS,
        "steps_per_side": repeats * steps,
        "off_steps_per_s": rate["off"],
        "on_steps_per_s": rate["on"],
        "on_over_off": rate["off"] / rate["on"],
        "off_standard_train_minutes": BUDGETS["standard"].steps / rate["off"] / 60,
        "on_standard_train_minutes": BUDGETS["standard"].steps / rate["on"] / 60,
        **terms,
    }


def _update_rate(plan: RunPlan, env: gym.Env, threads: int) -> dict[str, Any]:
    """The fp32 minibatch update of ``plan``'s policy (an actor-critic's: PPO family, VL-SAFE) against a
    large matrix multiply on the same ``threads``: its ms, GFLOP/s from the network's FLOP count, and the
    share of the multiply's rate it reaches. Empty for a learner without ``evaluate_actions`` (DDPG)."""
    model, _ = _fresh_model(plan, lambda: env, "fp32", plan.steps)
    if not hasattr(model.policy, "evaluate_actions"):
        return {}
    forward = forward_flops_per_sample(model.policy, random_batch(model.observation_space, 1, 0))
    update_s = time_updates(model, model.batch_size, updates=10)
    # Backward: a weight and an input gradient per layer, each as costly as its forward, but no input
    # gradient for the first layer, whose input is the image.
    update_flops = 3.0 * sum(forward.values()) - next(iter(forward.values()))
    update_gflops = update_flops * model.batch_size / update_s / 1e9
    reachable = matmul_gflops(threads)
    return {
        "update_rows": model.batch_size,
        "forward_mflop_per_sample": sum(forward.values()) / 1e6,
        "update_ms": 1e3 * update_s,
        "update_gflops": update_gflops,
        "matmul_gflops": reachable,
        "update_over_matmul": update_gflops / reachable,
        "update_profile_ms": profile_update(model, model.batch_size),
    }
