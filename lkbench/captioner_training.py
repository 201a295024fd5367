"""Training and measuring the ``learned`` captioner (``lkbench captioner train``, ``lkbench bench captioner``).

Data: frames of the shipped scenarios' roads, each episode's road, traffic and conditions drawn at
random (1-3 lanes of 3.5-5 m, guardrails or not, 0-10 cars: highway-env's traffic costs most of a
step; every lighting, weather and wear; the camera at 64 or 96 px), driven by the ``pid``
controller with steering noise so the ego wanders about its lane; one frame every
:data:`FRAME_STRIDE_STEPS` steps. Each frame is labelled with the slot values the ``template``
captioner reads off the simulator (the teacher), and enters training twice: as rendered and
mirrored left-right with the mirrored scene's labels.

Held-out frames (:func:`condition_frames`) come from episode seeds at and above
:data:`HELD_OUT_SEED_BASE`, which training never uses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.classical import LaneKeepingAssistant
from lkbench.atomic import write_with
from lkbench.env import LaneKeepingEnv
from lkbench.errors import InputError
from lkbench.plan import CAMERA_VIEW_M
from lkbench.scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from lkbench.semantic.frames import mirror_image
from lkbench.semantic.learned import INPUT_PX, SlotNet, network_input, predict, write_weights
from lkbench.semantic.template import CAPTION_SLOTS, template_slots
from lkbench.sensors.scene import SceneFacts
from lkbench.sensors.suite import ImageSensor

__all__ = [
    "CaptionerTraining",
    "LabelledFrames",
    "CONDITIONS",
    "HELD_OUT_SEED_BASE",
    "FRAME_STRIDE_STEPS",
    "labelled_frames",
    "condition_frames",
    "slot_accuracy",
    "fit_slot_net",
    "train_captioner",
]

ROADS = ("straight-clear", "curved-clear", "s-curve-guardrails", "loop-360", "paper")
"""Shipped scenarios whose road layouts the frames are drawn on."""
CAMERA_PX = (64, 96)
"""Camera sizes the frames are rendered at (the quick and standard budgets', and the scenarios' default), over
the same ground; the network reads them resized to 64 px. Smaller frames (the smoke budget's 32 px) read poorly."""
FRAME_STRIDE_STEPS = 4
"""Policy steps between two recorded frames of one episode (0.4 s at 10 Hz)."""
FRAMES_PER_EPISODE = 12
"""Short episodes: more roads, poses and traffic per frame rendered (a reset costs less than the traffic's steps)."""
HELD_OUT_SEED_BASE = 1_000_000
"""Episode seeds from here on are never used for training: the held-out frames of the benchmark."""
CONDITIONS: dict[str, dict[str, Any]] = {
    "day": {"lighting": "day", "weather": "clear", "marking_wear": 0.0},
    "night": {"lighting": "night", "weather": "clear", "marking_wear": 0.0},
    "rain": {"lighting": "day", "weather": "rain", "marking_wear": 0.0},
    "fog": {"lighting": "day", "weather": "fog", "marking_wear": 0.0},
    "worn": {"lighting": "day", "weather": "clear", "marking_wear": (0.15, 0.9)},
}
"""The conditions of the held-out frames (a ``(low, high)`` wear is drawn uniformly per episode)."""


@dataclass
class LabelledFrames:
    """Frames and their teacher labels: ``images`` (N, INPUT_PX, INPUT_PX, 3) uint8, ``labels`` (N, slots)
    int64 value indices in the order of :data:`CAPTION_SLOTS`."""

    images: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    def with_mirrors(self) -> LabelledFrames:
        """These frames and their left-right mirrors, labelled as the mirrored scene (twice as many)."""
        mirrored = _mirror_labels(self.labels)
        images = np.concatenate([self.images, np.stack([mirror_image(image) for image in self.images])])
        return LabelledFrames(images, np.concatenate([self.labels, mirrored]))


def _label_row(scene: SceneFacts) -> list[int]:
    slots = template_slots(scene)
    return [values.index(slots[name]) for name, values in CAPTION_SLOTS.items()]


def _mirror_labels(labels: np.ndarray) -> np.ndarray:
    """The labels of the mirrored frames: left and right swap in every slot value that names a side."""
    swap = {"left": "right", "right": "left"}
    mirrored = labels.copy()
    for column, values in enumerate(CAPTION_SLOTS.values()):
        table = [values.index(" ".join(swap.get(word, word) for word in value.split())) for value in values]
        mirrored[:, column] = np.asarray(table)[labels[:, column]]
    return mirrored


def random_scenario(rng: np.random.Generator, conditions: dict[str, Any] | None, view: str) -> Scenario:
    """A shipped road with random lanes, guardrails, traffic and camera size; ``conditions`` fixed or drawn."""
    while True:
        base = load_scenario(ROADS[int(rng.integers(len(ROADS)))]).to_dict()
        camera_px = int(rng.choice(CAMERA_PX))
        if conditions is None:
            wear = float(rng.uniform(0.0, 0.9)) if rng.random() < 0.5 else 0.0
            drawn = {
                "lighting": str(rng.choice(["day", "dusk", "night"])),
                "weather": str(rng.choice(["clear", "rain", "fog"])),
                "marking_wear": wear,
            }
        else:
            wear = conditions["marking_wear"]
            drawn = {**conditions, "marking_wear": float(rng.uniform(*wear)) if isinstance(wear, tuple) else wear}
        data = {
            **base,
            "road": {
                **base["road"],
                "lanes": int(rng.integers(1, 4)),
                "lane_width_m": float(rng.uniform(3.5, 5.0)),
                "guardrails": bool(rng.random() < 0.5),
            },
            "traffic": {**base["traffic"], "vehicles": int(rng.integers(0, 11))},
            "ego": {**base["ego"], "start": "random", "lane": None},
            "conditions": drawn,
            "camera": {
                **base["camera"],
                "view": view,
                "width_px": camera_px,
                "height_px": camera_px,
                "m_per_px": CAMERA_VIEW_M / camera_px,
            },
        }
        try:
            return scenario_from_dict(data, source="<captioner data>")
        except ScenarioError:  # e.g. three wide lanes on a tight arc: draw again
            continue


class _FrameRecorder:
    """A sensor with no observation entry that keeps every ``stride``-th frame and the scene's facts."""

    key = None
    reads_scene = True

    def __init__(self, stride: int):
        self.stride = stride
        self.frames: list[tuple[np.ndarray, SceneFacts]] = []

    def space(self) -> None:
        return None

    def observe(self, ego: Any, measured: Any) -> None:
        if measured.step > 0 and measured.step % self.stride == 0:
            self.frames.append((network_input(measured.image)[0], measured.facts()))


def _episode_frames(scenario: Scenario, seed: int, rng: np.random.Generator) -> list[tuple[np.ndarray, SceneFacts]]:
    recorder = _FrameRecorder(FRAME_STRIDE_STEPS)
    image = ImageSensor(scenario.camera.height_px, scenario.camera.width_px)
    env = LaneKeepingEnv(scenario, sensors=[image, recorder])
    driver = LaneKeepingAssistant()
    # Slowly varying steering noise (AR(1), ~1 s memory) makes the ego wander about its lane.
    noise_rad, wander_rad = 0.0, float(rng.uniform(0.0, 0.08))
    obs, _ = env.reset(seed=seed)
    for _ in range(FRAMES_PER_EPISODE * FRAME_STRIDE_STEPS):
        noise_rad = 0.9 * noise_rad + math.sqrt(1 - 0.9**2) * wander_rad * float(rng.normal())
        action = driver(obs, env)
        action[0] += noise_rad / scenario.ego.max_steering_rad
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return recorder.frames


def labelled_frames(
    count: int,
    seed: int,
    conditions: dict[str, Any] | None = None,
    view: str = "bev",
    progress: Callable[[int], None] | None = None,
) -> LabelledFrames:
    """``count`` frames of random episodes (episode ``k`` seeded ``seed + k``) and their teacher labels.

    :param conditions: lighting, weather and wear of every episode (see :data:`CONDITIONS`); None: drawn.
    :param progress: called with the number of frames so far after each episode.
    """
    images: list[np.ndarray] = []
    labels: list[list[int]] = []
    episode = 0
    while len(images) < count:
        rng = np.random.default_rng(seed + episode)
        for image, scene in _episode_frames(random_scenario(rng, conditions, view), seed + episode, rng):
            images.append(image)
            labels.append(_label_row(scene))
        episode += 1
        if progress is not None:
            progress(min(len(images), count))
    return LabelledFrames(np.stack(images[:count]), np.asarray(labels[:count], dtype=np.int64))


def condition_frames(count: int, view: str = "bev") -> dict[str, LabelledFrames]:
    """``count`` held-out frames per condition of :data:`CONDITIONS` (seeds from :data:`HELD_OUT_SEED_BASE`)."""
    return {
        name: labelled_frames(count, HELD_OUT_SEED_BASE + 10_000 * i, conditions, view)
        for i, (name, conditions) in enumerate(CONDITIONS.items())
    }


def slot_accuracy(net: SlotNet, frames: LabelledFrames) -> dict[str, Any]:
    """``{"slot_accuracy": {slot: fraction right}, "exact_match": fraction with every slot right, "frames": N}``."""
    right = predict(net, frames.images) == frames.labels
    return {
        "slot_accuracy": {name: float(right[:, i].mean()) for i, name in enumerate(CAPTION_SLOTS)},
        "exact_match": float(right.all(axis=1).mean()),
        "frames": len(frames),
    }


@dataclass
class CaptionerTraining:
    """How ``lkbench captioner train`` trains the learned captioner."""

    frames: int = 16_000
    """Rendered training frames (each also enters mirrored); a tenth more are rendered for validation."""
    epochs: int = 30
    """Passes over the training frames."""
    batch_size: int = 128
    """Frames per gradient step."""
    learning_rate: float = 2e-3
    """Adam's step size at the start; it falls to zero along a cosine."""
    seed: int = 0
    """Seeds the network's initial weights, the batch order and the training episodes (seed, seed + 1, ...)."""
    view: str = "bev"
    """The camera view the frames are rendered with (``bev`` or ``front``)."""

    def __post_init__(self) -> None:
        """Refuse (:class:`~lkbench.errors.InputError`, named by its option) a count below 1, a step size not > 0."""
        for name in ("frames", "epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise InputError(f"--{name.replace('_', '-')}: {getattr(self, name)} (allowed: >= 1)")
        if not self.learning_rate > 0:
            raise InputError(f"--learning-rate: {self.learning_rate:g} (allowed: > 0)")


def fit_slot_net(
    net: SlotNet,
    data: LabelledFrames,
    settings: CaptionerTraining,
    on_epoch: Callable[[int, float], None] | None = None,
) -> list[float]:
    """Train ``net`` on ``data`` (Adam, cosine learning rate, summed cross-entropy of the slots' heads).

    :param on_epoch: called with the epoch (from 1) and its mean loss after each epoch.
    :returns: the mean training loss of each epoch.
    """
    torch.manual_seed(settings.seed)
    optimiser = torch.optim.Adam(net.parameters(), lr=settings.learning_rate)
    steps = settings.epochs * math.ceil(len(data) / settings.batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=steps)
    images, labels = torch.from_numpy(data.images), torch.from_numpy(data.labels)
    order = torch.Generator().manual_seed(settings.seed)
    losses: list[float] = []
    for epoch in range(settings.epochs):
        net.train()
        total = 0.0
        for batch in torch.randperm(len(data), generator=order).split(settings.batch_size):
            logits = net(images[batch])
            heads = [
                torch.nn.functional.cross_entropy(logits[name], labels[batch, i])
                for i, name in enumerate(CAPTION_SLOTS)
            ]
            loss = torch.stack(heads).sum()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += loss.item() * len(batch)
        losses.append(total / len(data))
        net.eval()
        if on_epoch is not None:
            on_epoch(epoch + 1, losses[-1])
    return losses


def _rendered_frames(
    settings: CaptionerTraining, frames_file: Path | None, log: Callable[[str], None]
) -> tuple[LabelledFrames, LabelledFrames]:
    """The training and validation frames: read from ``frames_file`` when it exists, else rendered (and
    written there when given). Validation episodes are seeded after the training ones, below HELD_OUT_SEED_BASE."""
    validation_count = max(1, settings.frames // 10)
    wanted: dict[str, Any] = {"frames": settings.frames, "seed": settings.seed, "view": settings.view}
    if frames_file is not None and frames_file.is_file():
        with np.load(frames_file) as stored:
            found = {key: stored[key].item() for key in wanted if key in stored}
            if found != wanted:
                raise ValueError(
                    f"--frames-file: {frames_file} holds frames rendered with {found} (allowed: a file rendered with "
                    f"{wanted}, or a new path to render into)"
                )
            log(f"read {settings.frames} training and {validation_count} validation frames from {frames_file}")
            return (
                LabelledFrames(stored["train_images"], stored["train_labels"]),
                LabelledFrames(stored["validation_images"], stored["validation_labels"]),
            )
    log(f"rendering {settings.frames} training and {validation_count} validation frames ({settings.view} camera)")
    started = time.time()
    tenth = max(1, settings.frames // 10)
    shown = [0]

    def rendered(frames: int) -> None:
        if frames // tenth > shown[0]:
            shown[0] = frames // tenth
            log(f"  {frames}/{settings.frames} training frames ({time.time() - started:.0f} s)")

    training = labelled_frames(settings.frames, settings.seed, view=settings.view, progress=rendered)
    validation = labelled_frames(validation_count, settings.seed + 100_000, view=settings.view)
    if frames_file is not None:
        arrays: dict[str, Any] = {
            "train_images": training.images,
            "train_labels": training.labels,
            "validation_images": validation.images,
            "validation_labels": validation.labels,
        }
        write_with(frames_file, lambda partial: np.savez(partial, **arrays, **wanted))
    return training, validation


def train_captioner(
    settings: CaptionerTraining,
    out: Path,
    command: tuple[str, ...] = (),
    log: Callable[[str], None] = print,
    frames_file: Path | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Render (or read), label, train and write ``out/weights.pt`` and ``out/card.json``; return the card.

    :param frames_file: an ``.npz`` of rendered frames to read (when it exists and was rendered with these
        frames, seed and view) or to write, so that retraining need not render again.
    :param threads: torch threads of the training.
    :raises ValueError: for a ``frames_file`` rendered with other settings.
    """
    torch.set_num_threads(threads)
    started = time.time()
    training, validation = _rendered_frames(settings, frames_file, log)
    data = training.with_mirrors()
    log(f"{time.time() - started:.0f} s; training on {len(data)} frames (mirrors included)")
    net = SlotNet()

    def report(epoch: int, loss: float) -> None:
        exact = slot_accuracy(net, validation)["exact_match"]
        log(f"epoch {epoch}/{settings.epochs}: loss {loss:.3f}, validation exact match {exact:.3f}")

    losses = fit_slot_net(net, data, settings, report)
    card = {
        "captioner": "learned",
        "view": settings.view,
        "input_px": INPUT_PX,
        "slots": {name: list(values) for name, values in CAPTION_SLOTS.items()},
        "training": asdict(settings),
        "data": {
            "roads": list(ROADS),
            "camera_px": list(CAMERA_PX),
            "training_frames": len(training),
            "training_frames_with_mirrors": len(data),
            "validation_frames": len(validation),
            "frame_stride_steps": FRAME_STRIDE_STEPS,
            "teacher": "template captioner (the simulator's ground truth)",
        },
        "parameters": sum(p.numel() for p in net.parameters()),
        "gradient_steps": settings.epochs * math.ceil(len(data) / settings.batch_size),
        "loss_by_epoch": [round(value, 4) for value in losses],
        "validation": slot_accuracy(net, validation),
        "wall_s": round(time.time() - started, 1),
        "command": list(command),
    }
    write_weights(out, net, card)
    return card
