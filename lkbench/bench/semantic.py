"""``lkbench bench semantic`` and ``bench captioner``: the semantic channel's cost per caption and as a share
of the env step; the learned captioner's accuracy on held-out frames and its speed."""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

from baselines.classical import LaneKeepingAssistant
from lkbench.bench.harness import ms_per_call, torch_threads
from lkbench.captioner_training import condition_frames, slot_accuracy
from lkbench.env import LaneKeepingEnv
from lkbench.scenario import Scenario
from lkbench.semantic.blip import BlipCaptioner
from lkbench.semantic.captioners import build_captioner, with_captioner
from lkbench.semantic.channel import TokenEncoding, semantic_sensors
from lkbench.semantic.learned import LearnedCaptioner
from lkbench.semantic.tiny import write_tiny_blip
from lkbench.sensors.suite import default_sensors

__all__ = ["bench_semantic", "bench_captioner", "CAPTIONER_FRAMES"]


class _TimedSensor:
    """A sensor whose observe / reset / info calls add their time to ``seconds`` (for shares of a step)."""

    def __init__(self, sensor):
        self.sensor, self.key, self.seconds = sensor, sensor.key, 0.0
        self.reads_scene = getattr(sensor, "reads_scene", False)

    def space(self):
        return self.sensor.space()

    def _timed_call(self, fn, *args):
        start = time.perf_counter()
        value = fn(*args)
        self.seconds += time.perf_counter() - start
        return value

    def observe(self, ego, measured):
        return self._timed_call(self.sensor.observe, ego, measured)

    def reset(self) -> None:
        self._timed_call(self.sensor.reset)

    def info(self) -> dict:
        return self._timed_call(self.sensor.info)


def _ms_per_caption(captioner, encoding, frames: list, scenes: list, calls: int) -> float:
    """Mean ms of a cache miss (caption + encoding) over the recorded frames and facts, in turn."""
    return ms_per_call(
        lambda i: encoding.encode(captioner.caption(frames[i % len(frames)], scenes[i % len(scenes)])), calls
    )


def bench_semantic(scenario: Scenario, seconds: float = 5.0, steps: int = 1000) -> dict:
    """The semantic channel's cost: per caption, per 1,000 env steps, and as a share of the step.

    ``steps`` env steps of the ``pid`` driver with BLIP-FusePPO's observation (image, LiDAR, PID,
    ``semantic`` and ``semantic_mirror``) and the ``template`` captioner; the time inside the
    semantic sensors plus the scene facts they read, over the step's time (the driver's own time
    outside), is ``semantic_share_of_step``. Per caption (a cache miss: caption + encoding):
    ``template`` on the facts of that drive; a tiny random BLIP (``lkbench.semantic.tiny``) on its
    frames, for ``seconds / 5``. With ``semantic.captioner: blip`` in the scenario, its own
    checkpoint is timed too (``blip_ms_per_caption``). BLIP runs on one torch thread, as in
    training: on 2 shared cores, two threads made the tiny BLIP 20 times slower.
    """
    configured = (
        build_captioner(scenario.semantic, scenario.source, scenario.camera.view)
        if scenario.semantic.captioner == "blip"
        else None
    )
    template_scenario = with_captioner(scenario, "template")
    semantic = [_TimedSensor(sensor) for sensor in semantic_sensors(template_scenario)]
    env = LaneKeepingEnv(template_scenario, sensors=[*default_sensors(template_scenario), *semantic])
    facts_s = [0.0]
    build_facts = env.scene_observer.facts

    def timed_facts(**kwargs):
        start = time.perf_counter()
        facts = build_facts(**kwargs)
        facts_s[0] += time.perf_counter() - start
        return facts

    env.scene_observer.facts = timed_facts  # type: ignore[method-assign]  # timed in place for this measurement
    driver = LaneKeepingAssistant()
    counted = replace(semantic[0].sensor.counts)  # from our reset on, not the constructor's
    obs, _ = env.reset(seed=0)
    for sensor in semantic:
        sensor.seconds = 0.0  # times from the first timed step on
    facts_s[0] = 0.0
    frames, scenes, resets, step_s = [], [], 1, 0.0
    for _ in range(steps):
        action = driver(obs, env)
        start = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
        step_s += time.perf_counter() - start
        frames.append(env.measurements.image)
        scenes.append(env.measurements.scene)
    primary = semantic[0].sensor
    requests = primary.counts.requests - counted.requests
    hits, misses = primary.counts.hits - counted.hits, primary.counts.misses - counted.misses
    length = scenario.semantic.length
    with tempfile.TemporaryDirectory() as folder:
        tiny = BlipCaptioner(str(write_tiny_blip(Path(folder), "captioning")))
    blip_calls = max(3, int(seconds / 5 / 0.05))
    with torch_threads(1):
        tiny_ms = _ms_per_caption(tiny, TokenEncoding(tiny.vocabulary, length), frames, scenes, blip_calls)
        configured_ms = (
            None
            if configured is None
            else _ms_per_caption(configured, TokenEncoding(configured.vocabulary, length), frames, scenes, blip_calls)
        )
    result = {
        "scenario": scenario.name,
        "steps": steps,
        "resets": resets,
        "every_k_steps": scenario.semantic.every_k_steps,
        "template_ms_per_caption": _ms_per_caption(primary.captioner, primary.encoding, frames, scenes, 2000),
        "blip_tiny_ms_per_caption": tiny_ms,
        "captions_per_1000_steps": 1000.0 * requests / steps,
        "captioner_calls_per_1000_steps": 1000.0 * misses / steps,
        "cache_hit_rate": hits / requests,
        "semantic_share_of_step": (sum(s.seconds for s in semantic) + facts_s[0]) / step_s,
        "scene_facts_share_of_step": facts_s[0] / step_s,
        "step_ms": 1e3 * step_s / steps,
    }
    if configured is not None:
        result["blip_ms_per_caption"] = configured_ms
    return result


CAPTIONER_FRAMES = 300
"""Held-out frames per condition in ``bench captioner``."""


def bench_captioner(model: Path | None = None, frames_per_condition: int = CAPTIONER_FRAMES, calls: int = 2000) -> dict:
    """The learned captioner on held-out frames: per-slot accuracy and exact match per condition, and speed.

    Frames: ``frames_per_condition`` per condition of :data:`~lkbench.captioner_training.CONDITIONS`
    (day, night, rain, fog, worn), rendered from episode seeds training never uses, labelled by the
    template captioner. Speed: ``calls`` single-frame captions (the semantic channel captions one
    frame at a time) of 64 px frames on one torch thread, the caption's text included.

    :param model: a weights folder from ``lkbench captioner train``; None = the shipped weights.
    :returns: ``{"conditions": {name: {"slot_accuracy": {slot: x}, "exact_match": x, "frames": n}},
        "ms_per_caption": x, "model": folder}``.
    """
    captioner = LearnedCaptioner(model)
    with torch_threads(1):
        held_out = condition_frames(frames_per_condition, captioner.card["view"])
        conditions = {name: slot_accuracy(captioner.net, frames) for name, frames in held_out.items()}
        images = held_out["day"].images
        captioner.caption(images[0])  # warm-up
        ms_per_caption = ms_per_call(lambda i: captioner.caption(images[i % len(images)]), calls)
    return {"conditions": conditions, "ms_per_caption": ms_per_caption, "model": str(captioner.folder)}
