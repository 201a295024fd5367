"""One run: resolve the configuration, build env and agent, train, checkpoint, evaluate, write the run folder.

The run folder: ``config.yaml``, ``model.zip``, ``train.csv``, ``tb/``,
``eval.json``, ``eval_steps.parquet``, ``eval_episodes.parquet``, plus ``status.json`` whose
``state`` is ``running`` until the last file is in place, then ``complete`` (or ``failed`` /
``interrupted``). Every file is written atomically, so a folder whose status is not ``complete``
is never a finished run.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ValidationError

from baselines.registry import Method, PPOSettings, get_method
from lkbench.atomic import write_json, write_with, write_yaml
from lkbench.run_folder import TRAIN_LOG_COLUMNS, EvaluationFiles, RunFolder, RunInputError
from lkbench.scenario import Scenario, ScenarioError, deep_merge, format_errors, scenario_from_dict

__all__ = [
    "Budget",
    "BUDGETS",
    "RunPlan",
    "RunInputError",
    "plan_run",
    "plan_from_folder",
    "execute_run",
    "evaluate_run",
    "EVAL_SEED_BASE",
    "TORCH_THREADS",
    "method_env",
    "load_policy",
]

log = logging.getLogger(__name__)

EVAL_SEED_BASE = 1_000_000
"""Evaluation trial i resets with seed EVAL_SEED_BASE + i; training seeds must stay below it."""
TORCH_THREADS = 1
"""Torch threads of a run and of its evaluations: on 2 cores a second thread slows small networks and
BLIP down, and results depend on the thread count, so every run and evaluation uses the same."""


@dataclass(frozen=True)
class Budget:
    """A named preset of training steps, camera size and evaluation trials."""

    name: str
    steps: int
    camera_px: int
    eval_trials: int
    ppo_n_steps: int | None = None
    """Rollout length forced on PPO-family methods (None: the method's own, the paper's 2048)."""
    checkpoints: int = 5


BUDGETS = {
    b.name: b
    for b in [
        Budget("smoke", steps=256, camera_px=32, eval_trials=2, ppo_n_steps=128),
        Budget("quick", steps=8_192, camera_px=64, eval_trials=20, ppo_n_steps=1024),
        Budget("paper", steps=100_000, camera_px=224, eval_trials=100),
    ]
}
CAMERA_VIEW_M = 96 * 0.3
"""Every budget's camera sees the same ground width as the default 96 px at 0.3 m/px."""


@dataclass(frozen=True)
class RunPlan:
    """Everything a run needs, resolved and validated before anything is written."""

    method: Method
    scenario: Scenario
    settings: BaseModel
    seed: int
    steps: int
    budget: Budget
    eval_trials: int
    device: str
    n_envs: int
    command: tuple[str, ...] = field(default_factory=tuple)


def _parse_value(text: str) -> Any:
    # YAML reads "3e-4" as a string: numbers get a second chance as floats.
    value = yaml.safe_load(text) if text.strip() else ""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def parse_overrides(pairs: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split ``--set key=value`` pairs into method settings and ``scenario.``-prefixed scenario fields."""
    method: dict[str, Any] = {}
    scenario: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not all(key.split(".")):
            raise RunInputError(
                f"--set: {pair!r} is not key=value (allowed: name=value or scenario.section.field=value)"
            )
        if key.startswith("scenario."):
            target = scenario
            parts = key.split(".")[1:]
            for part in parts[:-1]:
                target = target.setdefault(part, {})
            target[parts[-1]] = _parse_value(text)
        else:
            method[key] = _parse_value(text)
    return method, scenario


def _resolve_device(device: str) -> str:
    from lkbench.device import resolve_device

    try:
        return resolve_device(device)
    except ValueError as exc:
        raise RunInputError(f"--device: {exc}") from None


def _checked_trials(trials: int) -> int:
    if trials < 1:
        raise RunInputError(f"--trials: {trials} (allowed: >= 1)")
    return trials


def plan_run(
    method: str,
    scenario: Scenario,
    steps: int | None = None,
    seed: int | None = None,
    budget: str = "smoke",
    captioner: str | None = None,
    device: str = "auto",
    n_envs: int = 1,
    overrides: list[str] | None = None,
    command: tuple[str, ...] = (),
    eval_trials: int | None = None,
) -> RunPlan:
    """Validate and resolve a run; raises :class:`RunInputError` (or ScenarioError) on bad input.

    Models the run needs (a BLIP folder, the embedding package) are checked here, before anything
    is written; ``captioner`` overrides the scenario's ``semantic.captioner``.
    """
    from lkbench.semantic import check_semantic, with_captioner

    chosen = get_method(method)
    if budget not in BUDGETS:
        raise RunInputError(f"--budget: {budget!r} (allowed: {', '.join(BUDGETS)})")
    preset = BUDGETS[budget]
    steps = preset.steps if steps is None else steps
    if steps < 1:
        raise RunInputError(f"--steps: {steps} (allowed: >= 1)")
    eval_trials = _checked_trials(preset.eval_trials if eval_trials is None else eval_trials)
    if n_envs < 1 or n_envs > 64:
        raise RunInputError(f"--n-envs: {n_envs} (allowed: 1..64)")
    drawn = seed is None
    if seed is None:
        seed = int(np.random.default_rng().integers(EVAL_SEED_BASE))
    if not 0 <= seed < EVAL_SEED_BASE:
        raise RunInputError(f"--seed: {seed} (allowed: 0..{EVAL_SEED_BASE - 1}; higher seeds are kept for evaluation)")
    method_overrides, scenario_overrides = parse_overrides(overrides or [])

    view_px = preset.camera_px
    data = scenario.to_dict()
    data["camera"] = {**data["camera"], "width_px": view_px, "height_px": view_px, "m_per_px": CAMERA_VIEW_M / view_px}
    data["reward"] = {**data["reward"], "variant": chosen.reward_variant}
    data = deep_merge(data, scenario_overrides)
    try:
        resolved = scenario_from_dict(data, source=scenario.source)
    except ScenarioError as exc:
        # The scenario itself was valid: what is wrong now came from --set.
        prefix = f"{scenario.source}: "
        raise ScenarioError([f"--set: scenario.{line.removeprefix(prefix)}" for line in exc.problems]) from None
    if captioner is not None:
        resolved = with_captioner(resolved, captioner)
    check_semantic(resolved, captions=chosen.uses_semantic, safety=chosen.scores_safety)

    if chosen.learns_in_rollouts and preset.ppo_n_steps and "n_steps" not in method_overrides:
        method_overrides["n_steps"] = preset.ppo_n_steps
    try:
        settings = chosen.resolve_settings(method_overrides)
    except ValidationError as exc:
        lines = format_errors(exc, "--set", chosen.settings or BaseModel)
        raise RunInputError("\n".join(line.replace("--set: ", "--set ", 1) for line in lines)) from None
    except ValueError as exc:
        raise RunInputError(f"--set: {exc}") from None
    if isinstance(settings, PPOSettings):  # the PPO family and VL-SAFE learn in rollouts
        rollout = settings.n_steps * n_envs
        if steps < rollout:
            raise RunInputError(
                f"--steps: {steps} is less than one PPO rollout of n_steps x n_envs = {rollout} "
                f"(allowed: --steps >= {rollout}, or --set n_steps=N with N <= {steps // n_envs})"
            )
        if settings.batch_size > rollout:
            raise RunInputError(
                f"--set batch_size: {settings.batch_size} exceeds the rollout of {rollout} steps "
                f"(allowed: <= {rollout})"
            )
    plan = RunPlan(
        chosen, resolved, settings, seed, steps, preset, eval_trials, _resolve_device(device), n_envs, command
    )
    if drawn:
        log.info("seed: %d (drawn at random; pass --seed %d to repeat this run)", seed, seed)
    return plan


def method_env(method: Method, scenario: Scenario, **kwargs):
    """The environment a method is trained and evaluated in: its observation keys, its reward variant.

    ``vl-safe`` also gets the safety scorer, which adds ``info['safety_p']`` and no observation.
    """
    from baselines.agents import sensors_for
    from lkbench.env import LaneKeepingEnv
    from lkbench.semantic import safety_sensor

    sensors = sensors_for(scenario, method.observation)
    if method.scores_safety:
        sensors.append(safety_sensor(scenario))
    return LaneKeepingEnv(scenario, sensors=sensors, **kwargs)


def _versions() -> dict[str, str]:
    names = [
        "lkbench",
        "torch",
        "stable-baselines3",
        "highway-env",
        "gymnasium",
        "numpy",
        "transformers",
        "opencv-python-headless",
    ]
    found = {"python": platform.python_version()}
    for name in names:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = "not installed"
    return found


def _config(plan: RunPlan) -> dict[str, Any]:
    return {
        "method": plan.method.name,
        "family": plan.method.family,
        "observation": list(plan.method.observation),
        "method_settings": plan.settings.model_dump(mode="json"),
        "seed": plan.seed,
        "steps": plan.steps,
        "budget": plan.budget.name,
        "captioner": plan.scenario.semantic.captioner if plan.method.uses_semantic else None,
        "n_envs": plan.n_envs,
        "device": plan.device,
        "evaluation": {
            "trials": plan.eval_trials,
            "seed_base": EVAL_SEED_BASE,
            "start": "random",
            "deterministic": True,
        },
        "scenario_source": plan.scenario.source,
        "scenario": plan.scenario.to_dict(),
        "command": list(plan.command),
        "versions": _versions(),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "torch_threads": TORCH_THREADS,
        },
    }


def _check_out_dir(out: Path) -> None:
    """Refuse an ``--out`` that is a file, holds something, or cannot be made and written (then make it)."""
    if out.exists() and not out.is_dir():
        raise RunInputError(f"--out: {out} is a file (allowed: a new or empty folder)")
    if out.is_dir() and any(out.iterdir()):
        raise RunInputError(
            f"--out: {out} already holds a run (state: {RunFolder(out).state() or 'unknown'}) "
            "(allowed: a new or empty folder)"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".lkbench-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunInputError(
            f"--out: cannot create or write {out} ({exc.strerror or exc}) (allowed: a folder you can write)"
        ) from None


class _TrainLog:
    """Callback pieces: per-episode rows of train.csv, a progress bar, TensorBoard charts."""

    def __init__(self, path: Path, total_steps: int, n_envs: int, show_progress: bool, resume_from: int = 0):
        self.path = path
        kept = []
        if resume_from and path.is_file():
            # Episodes logged after the checkpoint are trained again, so they are dropped.
            with path.open(newline="", encoding="utf-8") as old:
                kept = [row for row in list(csv.reader(old))[1:] if row and int(row[0]) <= resume_from]
        self.file = path.open("w", newline="", encoding="utf-8")
        self.writer = csv.writer(self.file)
        self.writer.writerow(TRAIN_LOG_COLUMNS)
        self.writer.writerows(kept)
        self.file.flush()
        self.offsets: list[list[float]] = [[] for _ in range(n_envs)]
        self.speeds: list[list[float]] = [[] for _ in range(n_envs)]
        self.returns = [0.0] * n_envs
        self.episodes = 0
        self.last_return = math.nan
        self.started = time.perf_counter()
        self.bar = None
        if show_progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total_steps, initial=resume_from, unit="step", dynamic_ncols=True, file=sys.stderr)
        self.resume_from = resume_from

    def step(self, timestep: int, rewards, dones, infos, logger) -> None:
        for i, info in enumerate(infos):
            self.offsets[i].append(abs(info["offset_m"]))
            self.speeds[i].append(info["speed_kmh"])
            self.returns[i] += float(rewards[i])
            if dones[i]:
                row = (
                    timestep,
                    self.returns[i],
                    len(self.offsets[i]),
                    float(np.mean(self.offsets[i])),
                    float(np.mean(self.speeds[i])),
                )
                self.writer.writerow(row)
                self.file.flush()
                logger.record("charts/episode_return", row[1])
                logger.record("charts/mean_abs_offset_m", row[3])
                logger.record("charts/mean_speed_kmh", row[4])
                self.last_return = row[1]
                self.episodes += 1
                self.offsets[i], self.speeds[i], self.returns[i] = [], [], 0.0
        if self.bar is not None:
            self.bar.update(len(infos))
            rate = (self.bar.n - self.resume_from) / max(time.perf_counter() - self.started, 1e-9)
            self.bar.set_postfix_str(
                f"{rate:.0f} steps/s, episodes {self.episodes}, last return {self.last_return:.1f}", refresh=False
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.file.close()


def _callback(train_log: _TrainLog, folder: RunFolder, every_steps: int, rollout_steps: int | None):
    """Feeds the train log and saves a checkpoint each time training passes a multiple of ``every_steps``.

    With ``rollout_steps`` (on-policy methods, which learn in whole rollouts) ``every_steps`` is a
    multiple of it and checkpoints are saved when the next rollout starts, i.e. after the update on
    the last one: a checkpoint of step N holds what N steps taught, and resuming from it trains the
    same rollouts an uninterrupted run would (a save at the rollout's last step would lose its update).
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class RunCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.saved_at = self.num_timesteps

        def _checkpoint(self) -> None:
            if self.num_timesteps // every_steps > self.saved_at // every_steps:
                write_with(folder.checkpoint_path(self.num_timesteps), lambda tmp: self.model.save(tmp))
                self.saved_at = self.num_timesteps

        def _on_rollout_start(self) -> None:
            if rollout_steps:
                self._checkpoint()

        def _on_step(self) -> bool:
            train_log.step(
                self.num_timesteps, self.locals["rewards"], self.locals["dones"], self.locals["infos"], self.logger
            )
            if not rollout_steps:
                self._checkpoint()
            return True

    return RunCallback()


def _checkpoint_every(plan: RunPlan) -> tuple[int, int | None]:
    """Steps between checkpoints and, for methods that learn in rollouts, the rollout length."""
    every = max(plan.steps // plan.budget.checkpoints, 1)
    n_steps = getattr(plan.settings, "n_steps", None)
    if n_steps is None:
        return every, None
    rollout = n_steps * plan.n_envs
    return max(rollout, every // rollout * rollout), rollout


def load_policy(method: Method, model_path: Path, device: str = "cpu", **kwargs):
    """Load a saved model of ``method`` (the registry knows its class); ``kwargs`` go to SB3's ``load``
    (``env=`` and ``tensorboard_log=`` to train on). A missing, truncated or foreign file is a
    :class:`RunInputError` naming it."""
    import zipfile

    if not Path(model_path).is_file():
        raise RunInputError(f"{model_path}: missing (allowed: the model file lkbench run saved)")
    try:
        return method.load_model(model_path, device=device, **kwargs)
    except (zipfile.BadZipFile, EOFError, KeyError, ValueError, RuntimeError, OSError) as exc:
        raise RunInputError(
            f"{model_path}: not a readable {method.name} model ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:200]}) (allowed: the model file lkbench run saved; "
            "train it again)"
        ) from None


def _evaluate(
    method: Method, scenario: Scenario, controller, trials: int, files: EvaluationFiles, identity: dict[str, Any]
) -> dict[str, Any]:
    """The evaluation protocol: ``trials`` deterministic drives from ``random`` starts, trial i reset with
    seed EVAL_SEED_BASE + i (the same drives for every method); writes the evaluation's ``files``
    (metrics, per-step log, one row per trial: seed, steps, return, end flags, completion, end reason)."""
    from lkbench.evaluation import run_episodes
    from lkbench.metrics import bootstrap_ci

    eval_scenario = scenario.model_copy(update={"ego": scenario.ego.model_copy(update={"start": "random"})})
    started = time.perf_counter()
    rollout = run_episodes(method_env(method, eval_scenario), controller, trials, EVAL_SEED_BASE)
    wall_s = time.perf_counter() - started
    ci = bootstrap_ci(rollout.steps, rollout.episodes, rollout.lane_width_m, rollout.target_speed_kmh, seed=0)
    result = {
        **rollout.metrics(),
        "ci95": {k: list(v) for k, v in ci.items()},
        **identity,
        "scenario": scenario.name,
        "trials": trials,
        "eval_seed_base": EVAL_SEED_BASE,
        "lane_width_m": rollout.lane_width_m,
        "target_speed_kmh": rollout.target_speed_kmh,
        "wall_s": wall_s,
    }
    write_with(files.steps_path, lambda tmp: rollout.steps.to_parquet(tmp, index=False))
    write_with(files.episodes_path, lambda tmp: rollout.episodes.to_parquet(tmp, index=False))
    write_json(files.json_path, result)
    return result


SENSING_SECTIONS = ("camera", "lidar", "lane_detector", "pid", "semantic", "reward", "termination")
"""Scenario sections a trained model depends on: kept from the run when it is driven on another scenario."""


def evaluate_run(folder: Path, trials: int = 100, other: Scenario | None = None) -> dict[str, Any]:
    """Re-evaluate the finished run in ``folder`` with ``trials`` trials, on its scenario or on ``other``.

    On its own scenario the run's ``eval.json`` and ``eval_steps.parquet`` are rewritten; on another
    one the results go beside them as ``eval-NAME.json``, ``eval_steps-NAME.parquet`` and
    ``eval_episodes-NAME.parquet``. ``other`` supplies the road, traffic, ego, episode and
    conditions; the run keeps its sensing, reward and termination settings
    (:data:`SENSING_SECTIONS`) because its model was trained on them.
    """
    import torch

    from baselines.agents import policy_controller
    from baselines.classical import LaneKeepingAssistant

    run = RunFolder(folder)
    _checked_trials(trials)
    run.require_complete()
    torch.set_num_threads(TORCH_THREADS)
    config, method = run.read_config()
    scenario = scenario_from_dict(config["scenario"], source=str(run.config_path))
    if other is not None:
        data = other.to_dict()
        data.update({key: config["scenario"][key] for key in SENSING_SECTIONS})
        scenario = scenario_from_dict(data, source=other.source)
    controller = policy_controller(load_policy(method, run.model_path)) if method.trains else LaneKeepingAssistant()
    return _evaluate(
        method,
        scenario,
        controller,
        trials,
        run.evaluation(other.name if other is not None else None),
        {
            "method": method.name,
            "seed": config["seed"],
            "budget": config["budget"],
            "steps_trained": config["steps"] if method.trains else 0,
            "trained_on": config["scenario"]["name"],
        },
    )


def plan_from_folder(folder: Path) -> RunPlan:
    """The plan a run folder was started with, read back from its ``config.yaml`` (for ``--resume``)."""
    run = RunFolder(folder)
    config, method = run.read_config()
    config_path = run.config_path
    try:
        settings = method.resolve_settings(config["method_settings"] or {})
        budget = BUDGETS[config["budget"]]
        numbers = int(config["seed"]), int(config["steps"]), int(config["evaluation"]["trials"]), int(config["n_envs"])
    except (ValidationError, KeyError, TypeError, ValueError) as exc:
        raise RunInputError(
            f"{config_path}: not as lkbench run wrote it ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})"
        ) from None
    seed, steps, trials, n_envs = numbers
    return RunPlan(
        method,
        scenario_from_dict(config["scenario"], source=str(config_path)),
        settings,
        seed,
        steps,
        budget,
        trials,
        _resolve_device(config["device"]),
        n_envs,
        tuple(config.get("command") or ()),
    )


def execute_run(plan: RunPlan, out: Path, show_progress: bool = True, resume: bool = False) -> dict[str, Any]:
    """Train (unless classical), evaluate and write the run folder; returns eval metrics (with ``ci95``).

    With ``resume`` the folder is an unfinished run of this plan: training continues from its last
    checkpoint (the step count, weights and optimiser state; DDPG's replay buffer is not saved and
    starts empty), or from scratch when it has none.
    """
    import torch

    from baselines.agents import policy_controller
    from baselines.classical import LaneKeepingAssistant

    out = Path(out)
    run = RunFolder(out)
    checkpoint, done_steps, trained = None, 0, False
    if resume:
        if run.state() == "complete":
            raise RunInputError(f"--resume: {out} is already complete (allowed: an unfinished run folder)")
        # model.zip is written once training has ended: then only the evaluation is left to do.
        trained = plan.method.trains and run.model_path.is_file()
        checkpoint, done_steps = run.last_checkpoint() if plan.method.trains and not trained else (None, 0)
        done_steps = plan.steps if trained else done_steps
    else:
        _check_out_dir(out)
    started = time.time()
    run.write_status("running", started_unix=started, resumed_from_step=done_steps)
    if not resume:
        write_yaml(run.config_path, _config(plan))
    torch.set_num_threads(TORCH_THREADS)
    torch.manual_seed(plan.seed)
    np.random.seed(plan.seed % 2**32)
    train_log = None
    try:
        if trained:
            controller = policy_controller(load_policy(plan.method, run.model_path, plan.device))
        elif plan.method.trains:
            from stable_baselines3.common.env_util import make_vec_env

            # A resumed run seeds its environments by the checkpoint's step, not to replay the first episodes.
            vec_env = make_vec_env(
                lambda: method_env(plan.method, plan.scenario), n_envs=plan.n_envs, seed=plan.seed + done_steps
            )
            if checkpoint is None:
                model = plan.method.build_model(
                    vec_env, plan.settings, plan.seed, plan.device, str(run.tensorboard_dir), plan.steps
                )
            else:
                model = load_policy(
                    plan.method, checkpoint, plan.device, env=vec_env, tensorboard_log=str(run.tensorboard_dir)
                )
            train_log = _TrainLog(run.train_log_path, plan.steps, plan.n_envs, show_progress, resume_from=done_steps)
            every, rollout = _checkpoint_every(plan)
            model.learn(
                plan.steps - done_steps,
                callback=_callback(train_log, run, every, rollout),
                tb_log_name="run",
                reset_num_timesteps=checkpoint is None,
            )
            train_log.close()
            write_with(run.model_path, lambda tmp: model.save(tmp))
            controller = policy_controller(model)
            vec_env.close()
        else:
            write_with(run.train_log_path, lambda tmp: tmp.write_text(",".join(TRAIN_LOG_COLUMNS) + "\n"))
            controller = LaneKeepingAssistant()
        result = _evaluate(
            plan.method,
            plan.scenario,
            controller,
            plan.eval_trials,
            run.evaluation(),
            {
                "method": plan.method.name,
                "seed": plan.seed,
                "budget": plan.budget.name,
                "steps_trained": plan.steps if plan.method.trains else 0,
            },
        )
        finished = time.time()
        run.write_status(
            "complete",
            started_unix=started,
            finished_unix=finished,
            wall_s=finished - started,
            resumed_from_step=done_steps,
        )
        return result
    except KeyboardInterrupt:
        run.write_status("interrupted", started_unix=started, stopped_unix=time.time())
        raise
    except Exception as exc:
        run.write_status(
            "failed", started_unix=started, error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc()
        )
        raise
    finally:
        if train_log is not None:
            train_log.close()
