"""One run: train (unless classical), checkpoint, evaluate and write the run folder.

A plan (:mod:`lkbench.plan`) says what to run; :class:`~lkbench.run_folder.RunFolder` where it goes;
:mod:`lkbench.protocol` how it is evaluated. ``status.json`` says ``running`` until the last file
is in place, then ``complete`` (or ``failed`` / ``interrupted``), so a folder whose status is not
``complete`` is never a finished run.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter
from tqdm import tqdm

from baselines.agents import load_replay, save_replay, training_env
from baselines.registry import LearnerSettings
from lkbench.atomic import write_with, write_yaml
from lkbench.plan import RunPlan, machine_record, run_config
from lkbench.protocol import evaluate, evaluate_checkpoints, load_policy, method_env, training_levels
from lkbench.run_folder import (
    DIAGNOSTICS_COLUMNS,
    TRAIN_LOG_COLUMNS,
    TRAIN_LOG_TERMS,
    RunFolder,
    RunInputError,
    normalizer_beside,
)
from lkbench.stopping import StopAtNextStep

__all__ = ["execute_run", "resume_point"]

DIAGNOSTICS_WINDOW_STEPS = 2048
"""Steps per row of steering statistics for learners that do not learn in rollouts (DDPG)."""


class _TrainLog:
    """Callback pieces: per-episode rows of train.csv, a progress bar, TensorBoard charts."""

    def __init__(self, path: Path, total_steps: int, n_envs: int, show_progress: bool, resume_from: int = 0):
        self.path = path
        kept = _kept_rows(path, resume_from)
        self.file = path.open("w", newline="", encoding="utf-8")
        self.writer = csv.writer(self.file)
        self.writer.writerow(TRAIN_LOG_COLUMNS)
        self.writer.writerows(kept)
        self.file.flush()
        self.offsets: list[list[float]] = [[] for _ in range(n_envs)]
        self.speeds: list[list[float]] = [[] for _ in range(n_envs)]
        self.term_sums = np.zeros((n_envs, len(TRAIN_LOG_TERMS)))
        self.returns = [0.0] * n_envs
        self.episodes = 0
        self.last_return = math.nan
        self.started = time.perf_counter()
        self.bar = None
        if show_progress:
            self.bar = tqdm(total=total_steps, initial=resume_from, unit="step", dynamic_ncols=True, file=sys.stderr)
        self.resume_from = resume_from

    def step(self, timestep: int, dones, infos, logger) -> None:
        for i, info in enumerate(infos):
            self.offsets[i].append(abs(info["offset_m"]))
            self.speeds[i].append(info["speed_kmh"])
            # The environment's reward, also when the learner trains on normalised ones.
            rewards = info["rewards"]
            self.returns[i] += float(rewards["total"])
            self.term_sums[i] += [rewards.get(term, 0.0) for term in TRAIN_LOG_TERMS]
            if dones[i]:
                length = len(self.offsets[i])
                episode_return = self.returns[i]
                mean_abs_offset_m, mean_speed_kmh = float(np.mean(self.offsets[i])), float(np.mean(self.speeds[i]))
                # An episode's reward has the same terms at every step: those of its last one.
                means = [
                    float(total) / length if term in rewards else ""
                    for term, total in zip(TRAIN_LOG_TERMS, self.term_sums[i])
                ]
                self.writer.writerow(
                    (
                        timestep,
                        episode_return,
                        length,
                        mean_abs_offset_m,
                        mean_speed_kmh,
                        info.get("end_reason") or "",
                        *means,
                    )
                )
                self.file.flush()
                logger.record("charts/episode_return", episode_return)
                logger.record("charts/mean_abs_offset_m", mean_abs_offset_m)
                logger.record("charts/mean_speed_kmh", mean_speed_kmh)
                self.last_return = episode_return
                self.episodes += 1
                self.offsets[i], self.speeds[i], self.returns[i] = [], [], 0.0
                self.term_sums[i] = 0.0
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


def _kept_rows(path: Path, resume_from: int) -> list[list[str]]:
    """Rows of a training CSV logged up to the checkpoint a run resumes from (later ones are trained again)."""
    if not resume_from or not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as old:
        return [row for row in list(csv.reader(old))[1:] if row and int(row[0]) <= resume_from]


class _Diagnostics(KVWriter):
    """``diagnostics.csv``: what the learner logs at each update (losses, entropy, KL, explained variance,
    ...) and, every ``window_steps``, statistics of the steering and target speed it applied, one
    (timestep, name, value) row each.

    Plugged into stable-baselines3's logger as one more output format; ``time/`` entries are left out.
    """

    def __init__(self, path: Path, max_steering_rad: float, window_steps: int, resume_from: int = 0):
        kept = _kept_rows(path, resume_from)
        self.file = path.open("w", newline="", encoding="utf-8")
        self.writer = csv.writer(self.file)
        self.writer.writerow(DIAGNOSTICS_COLUMNS)
        self.writer.writerows(kept)
        self.max_steering_rad = max_steering_rad
        self.window_steps = window_steps
        self.steering_rad: list[float] = []
        self.target_speed_kmh: list[float] = []
        self.timestep = resume_from

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        rows = [
            (step, key, float(value))
            for key, value in sorted(key_values.items())
            if not key.startswith("time/") and isinstance(value, (int, float, np.floating, np.integer))
        ]
        self.writer.writerows(rows)
        self.file.flush()

    def step(self, timestep: int, infos) -> None:
        self.steering_rad.extend(info["steering_rad"] for info in infos)
        self.target_speed_kmh.extend(info["target_speed_kmh"] for info in infos)
        if len(self.steering_rad) >= self.window_steps:
            steering = np.asarray(self.steering_rad)
            at_bound = np.abs(steering) >= 0.999 * self.max_steering_rad
            target_speed = np.asarray(self.target_speed_kmh)
            self.writer.writerows(
                [
                    (timestep, "actions/steering_mean_rad", float(steering.mean())),
                    (timestep, "actions/steering_std_rad", float(steering.std())),
                    (timestep, "actions/steering_at_bound_fraction", float(at_bound.mean())),
                    (timestep, "actions/target_speed_mean_kmh", float(target_speed.mean())),
                    # the action's lower bound asks the car to stop: a learner stuck there stalls
                    (timestep, "actions/target_speed_zero_fraction", float((target_speed < 0.5).mean())),
                ]
            )
            self.file.flush()
            self.steering_rad, self.target_speed_kmh = [], []

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


def _callback(
    train_log: _TrainLog,
    diagnostics: _Diagnostics,
    folder: RunFolder,
    every_steps: int,
    rollout_steps: int | None,
    stop: StopAtNextStep,
):
    """Feeds the train log, saves a checkpoint each time training passes a multiple of ``every_steps``
    and ends training at the next step once ``stop`` is requested.

    With ``rollout_steps`` (on-policy methods, which learn in whole rollouts) ``every_steps`` is a
    multiple of it and checkpoints are saved when the next rollout starts, i.e. after the update on
    the last one: a checkpoint of step N holds what N steps taught, and resuming from it trains the
    same rollouts an uninterrupted run would (a save at the rollout's last step would lose its update).
    ``resume_steps`` is the step the model stands at: for those methods the start of the rollout
    being collected (nothing has learnt from its steps yet), else the last step taken.
    """

    class RunCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.saved_at = self.resume_steps = self.num_timesteps
            self.logger.output_formats.append(diagnostics)

        def _checkpoint(self) -> None:
            if self.num_timesteps // every_steps > self.saved_at // every_steps:
                _save_model(self.model, folder.checkpoint_path(self.num_timesteps))
                self.saved_at = self.num_timesteps

        def _on_rollout_start(self) -> None:
            if rollout_steps:
                self._checkpoint()
                self.resume_steps = self.num_timesteps

        def _on_step(self) -> bool:
            if stop.requested:
                return False  # an off-policy learner does not store this step: resume_steps stays put
            train_log.step(self.num_timesteps, self.locals["dones"], self.locals["infos"], self.logger)
            diagnostics.step(self.num_timesteps, self.locals["infos"])
            if not rollout_steps:
                self._checkpoint()
                self.resume_steps = self.num_timesteps
            return True

    return RunCallback()


def _checkpoint_every(plan: RunPlan) -> tuple[int, int | None]:
    """Steps between checkpoints and, for methods that learn in rollouts, the rollout length."""
    every = max(plan.steps // plan.budget.checkpoints, 1)
    rollout = plan.rollout_steps
    if rollout is None:
        return every, None
    return max(rollout, every // rollout * rollout), rollout


def resume_point(plan: RunPlan, run: RunFolder) -> tuple[Path | None, int, bool]:
    """Where an unfinished run goes on: (model or None, steps trained, whether training has ended).

    ``model.zip`` is written once training has ended: then only the evaluation is left to do. Else
    the model is the newer of the last checkpoint and the resume point a stopped run saved.
    """
    if not plan.method.trains:
        return None, 0, False
    if run.model_path.is_file():
        return None, plan.steps, True
    checkpoint, checkpoint_steps = run.last_checkpoint()
    resume, resume_steps = run.resume_point()
    # At equal steps the resume point wins: it may hold a replay buffer.
    if resume is not None and resume_steps >= checkpoint_steps:
        return resume, resume_steps, False
    return checkpoint, checkpoint_steps, False


def _save_model(model: Any, model_path: Path) -> None:
    """``model`` at ``model_path`` and, with ``normalize_reward``, its reward normaliser beside it."""
    normalizer = model.get_vec_normalize_env()
    if normalizer is not None:
        write_with(normalizer_beside(model_path), lambda tmp: normalizer.save(str(tmp)))
    write_with(model_path, lambda tmp: model.save(tmp))


def _save_resume_point(run: RunFolder, model: Any, steps: int) -> None:
    """Save ``model`` (set back to ``steps``) with its reward normaliser and replay buffer in ``resume/``."""
    model.num_timesteps = steps

    def write(model_path: Path, replay_dir: Path) -> None:
        _save_model(model, model_path)
        save_replay(model, replay_dir)

    run.write_resume_point(steps, write)


def execute_run(plan: RunPlan, out: Path, show_progress: bool = True, resume: bool = False) -> dict[str, Any]:
    """Train (unless classical), evaluate and write the run folder; returns eval metrics (with ``ci95``).

    With ``resume`` the folder is an unfinished run of this plan: training continues from the newer of
    its last checkpoint and its resume point (the step count, weights and optimiser state), or from
    scratch when it has neither. Only a resume point holds DDPG's replay buffer: from a checkpoint
    (a run that was killed rather than asked to stop) DDPG goes on with an empty one.

    Asked to stop while training (Ctrl-C, SIGTERM), the run saves a resume point at the step it has
    reached (see :class:`StopAtNextStep`), marks itself ``interrupted`` and raises ``KeyboardInterrupt``.
    """
    out = Path(out)
    run = RunFolder(out)
    checkpoint, done_steps, trained = None, 0, False
    earlier_wall_s: float | None = 0.0
    machines: list[dict[str, Any]] | None = []
    if resume:
        if run.state() == "complete":
            raise RunInputError(f"--resume: {out} is already complete (allowed: an unfinished run folder)")
        checkpoint, done_steps, trained = resume_point(plan, run)
        earlier_wall_s, machines = run.earlier_wall_s(), run.machines()
    else:
        run.create()
    started = time.time()
    # What every status of this part carries on: where it resumed and, when known, how long it has
    # worked and on which machines (a run resumed on another CPU kind is not one that repeats bit for bit).
    resumed: dict[str, Any] = {"resumed_from_step": done_steps}
    if earlier_wall_s is not None:
        resumed["earlier_wall_s"] = earlier_wall_s
    if machines is not None:
        here = machine_record(plan.threads, plan.device)
        resumed["machines"] = machines if here in machines else [*machines, here]
    run.write_status("running", started_unix=started, **resumed)
    if not resume:
        write_yaml(run.config_path, run_config(plan))
    torch.set_num_threads(plan.threads)
    torch.manual_seed(plan.seed)
    np.random.seed(plan.seed % 2**32)
    train_log: _TrainLog | None = None
    diagnostics: _Diagnostics | None = None
    try:
        with run.marking_failures(started, **resumed):
            if trained:
                model = load_policy(plan.method, run.model_path, plan.device)
            elif plan.method.trains:
                # A resumed run seeds its environments by the checkpoint's step, not to replay the first episodes.
                vec_env = training_env(
                    make_vec_env(
                        lambda: method_env(plan.method, plan.scenario, levels=training_levels(plan)),
                        n_envs=plan.n_envs,
                        seed=plan.seed + done_steps,
                    ),
                    cast(LearnerSettings, plan.settings),  # a method that trains has a learner's settings
                    normalizer_beside(checkpoint) if checkpoint is not None else None,
                )
                if checkpoint is None:
                    model = plan.method.build_model(
                        vec_env, plan.settings, plan.seed, plan.device, str(run.tensorboard_dir), plan.steps
                    )
                else:
                    model = load_policy(
                        plan.method, checkpoint, plan.device, env=vec_env, tensorboard_log=str(run.tensorboard_dir)
                    )
                    from_resume_point = checkpoint.parent == run.resume_dir
                    replayed = load_replay(model, run.replay_dir if from_resume_point else None)
                    if replayed is not None:  # an off-policy learner: say how much of its replay came back
                        resumed["replay_transitions_restored"] = replayed
                        run.write_status("running", started_unix=started, **resumed)
                        if from_resume_point and not run.replay_dir.is_dir():
                            # A copy of the folder without its ignored files, say: not the run it was.
                            print(
                                f"{out}: the resume point has no replay buffer ({run.replay_dir} is missing); "
                                "training goes on with an empty one",
                                file=sys.stderr,
                            )
                train_log = _TrainLog(
                    run.train_log_path, plan.steps, plan.n_envs, show_progress, resume_from=done_steps
                )
                every, rollout = _checkpoint_every(plan)
                diagnostics = _Diagnostics(
                    run.diagnostics_path,
                    plan.scenario.ego.max_steering_rad,
                    rollout or DIAGNOSTICS_WINDOW_STEPS,
                    done_steps,
                )
                with StopAtNextStep() as stop:
                    callback = _callback(train_log, diagnostics, run, every, rollout, stop)
                    model.learn(
                        plan.steps - done_steps,
                        callback=callback,
                        tb_log_name="run",
                        reset_num_timesteps=checkpoint is None,
                    )
                    # A stop asked during the last update came too late to cut training short.
                    cut_short = stop.requested and model.num_timesteps < plan.steps
                    if cut_short and callback.resume_steps > done_steps:
                        _save_resume_point(run, model, callback.resume_steps)
                if not cut_short:
                    train_log.close()
                    write_with(run.model_path, lambda tmp: model.save(tmp))
                    run.drop_resume_point()
                    vec_env.close()
                if stop.requested:
                    raise KeyboardInterrupt
            else:
                write_with(run.train_log_path, lambda tmp: tmp.write_text(",".join(TRAIN_LOG_COLUMNS) + "\n"))
                model = None
            if plan.method.trains and plan.budget.checkpoint_trials:
                evaluate_checkpoints(out, plan.budget.checkpoint_trials, workers=plan.threads)
            result = evaluate(
                plan.method,
                plan.scenario,
                model,
                plan.eval_trials,
                run.evaluation(),
                {
                    "method": plan.method.name,
                    "seed": plan.seed,
                    "budget": plan.budget.name,
                    "steps_trained": plan.steps if plan.method.trains else 0,
                    **({"precision": plan.precision} if plan.method.trains else {}),
                },
                workers=plan.threads,
            )
            finished = time.time()
            run.write_status(
                "complete",
                started_unix=started,
                finished_unix=finished,
                wall_s=finished - started + (earlier_wall_s or 0.0),
                **resumed,
            )
            return result
    finally:
        for log in (train_log, diagnostics):
            if log is not None:
                log.close()
