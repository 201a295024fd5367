"""``lkbench bench eval``: evaluation trials per minute of one model, serial beside the protocol's batched way."""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path

import torch
from stable_baselines3.common.env_util import make_vec_env

from baselines.agents import BatchedPolicy
from lkbench.evaluation import run_episodes, run_trials_batched
from lkbench.plan import plan_run
from lkbench.protocol import EVAL_BATCH, EVAL_SEED_BASE, TORCH_THREADS, evaluation_scenario, load_policy, method_env
from lkbench.run_folder import RunFolder, RunInputError
from lkbench.scenario import Scenario, scenario_from_dict

__all__ = ["bench_eval"]


def bench_eval(
    scenario: Scenario,
    method: str = "blip-fuseppo",
    trials: int = EVAL_BATCH,
    workers: int = TORCH_THREADS,
    sides: tuple[str, ...] = ("serial", "batched"),
    budget: str = "standard",
    run: Path | None = None,
) -> dict:
    """Evaluation trials per minute, serial and batched, of one model on the same trials.

    ``serial`` is the protocol as it was before batching: one environment, a batch-1 forward per step.
    ``batched`` is the protocol's (:func:`lkbench.protocol.evaluate`): EVAL_BATCH trials in lockstep,
    one fixed-width forward per step, their environments in ``workers`` processes (their start-up
    included). Both drive the same ``trials`` trials of the evaluation (random starts, seeds from
    EVAL_SEED_BASE). The model is the finished run's in ``run`` on its own scenario, else a fresh
    ``method`` model with the ``budget``'s camera and the auto precision; an untrained model leaves
    the lane within seconds, so its trials are short and resets weigh more than in a real evaluation:
    ``*_steps_per_trial`` shows it, and ``*_steps_per_s`` is the rate per step. ``same_trials`` says
    whether both sides logged the same trial lengths and end reasons (batch 1 and a batch of
    EVAL_BATCH differ by ~1e-9 in the actions, which rarely changes a trial).
    """
    torch.set_num_threads(TORCH_THREADS)
    if run is not None:
        folder = RunFolder(run)
        folder.require_complete()
        config, chosen = folder.read_config()
        if not chosen.trains:
            raise RunInputError(f"--run: {run} is a {chosen.name} run, which has no model (allowed: a learner's run)")
        run_scenario = scenario_from_dict(config["scenario"], source=str(folder.config_path))
        model = load_policy(chosen, folder.model_path)
        method = chosen.name
    else:
        plan = plan_run(method, scenario, seed=0, budget=budget, device="cpu")
        chosen, run_scenario = plan.method, plan.scenario
        vec_env = make_vec_env(lambda: method_env(chosen, run_scenario), n_envs=1, seed=0)
        model = chosen.build_model(vec_env, plan.settings, 0, "cpu", None, 1)
    eval_scenario = evaluation_scenario(run_scenario)
    make_env = partial(method_env, chosen, eval_scenario)
    seconds, episodes = {}, {}
    for side in sides:
        start = time.perf_counter()
        if side == "serial":
            rollout = run_episodes(
                make_env(), lambda obs, env: model.predict(obs, deterministic=True)[0], trials, EVAL_SEED_BASE
            )
        else:
            policy = BatchedPolicy(model, EVAL_BATCH)
            rollout = run_trials_batched(eval_scenario, make_env, policy, trials, EVAL_SEED_BASE, EVAL_BATCH, workers)
        seconds[side] = time.perf_counter() - start
        episodes[side] = rollout.episodes
    result: dict = {
        "method": method,
        "scenario": eval_scenario.name,
        "model": str(run) if run is not None else "untrained",
        "trials": trials,
        "workers": workers,
    }
    for side in sides:
        steps = int(episodes[side]["steps"].sum())
        result[f"{side}_trials_per_min"] = 60 * trials / seconds[side]
        result[f"{side}_steps_per_s"] = steps / seconds[side]
        result[f"{side}_steps_per_trial"] = steps / trials
    if len(sides) == 2:
        result["batched_over_serial"] = seconds["serial"] / seconds["batched"]
        columns = ["steps", "end_reason"]
        result["same_trials"] = bool(episodes["serial"][columns].equals(episodes["batched"][columns]))
    return result
