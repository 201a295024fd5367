"""The ``learned`` captioner: a small CNN that reads the camera frame, and only the frame.

It predicts one value per slot of the template grammar (:data:`~lkbench.semantic.template.CAPTION_SLOTS`:
lane count, road shape, the ego's lane, the leader, traffic beside, guardrails, lighting, weather,
wear) and writes them out as the template captioner would, in its closed vocabulary, so the policy
side sees the same kind of tokens. It is trained on frames labelled by the template captioner
(``lkbench captioner train``, :mod:`lkbench.captioner_training`); the weights trained here
ship inside the package (:data:`~lkbench.semantic.learned_weights.SHIPPED_FOLDER`, about 0.4 MB), so it
works offline after ``pip install``. Their folders and cards: :mod:`lkbench.semantic.learned_weights`.

This module imports torch: the captioner factory (:func:`~lkbench.semantic.captioners.build_captioner`)
imports it only when a scenario asks for ``captioner: learned``.
"""

from __future__ import annotations

from collections.abc import Hashable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from lkbench.atomic import write_json
from lkbench.semantic.frames import image_key
from lkbench.semantic.learned_weights import CARD_FILE, SHIPPED_FOLDER, WEIGHTS_FILE, read_card
from lkbench.semantic.models import ModelUnavailableError
from lkbench.semantic.template import CAPTION_SLOTS, TEMPLATE_VOCABULARY, caption_text, slot_phrases
from lkbench.semantic.vocabulary import Vocabulary
from lkbench.sensors.scene import SceneFacts

__all__ = [
    "INPUT_PX",
    "LearnedCaptioner",
    "SlotNet",
    "NumpySlotNet",
    "choose_values",
    "network_input",
    "predict",
    "read_weights",
    "write_weights",
]

INPUT_PX = 64
"""The network reads frames resized (area-averaged) to this many pixels square."""


def network_input(images: np.ndarray) -> np.ndarray:
    """``(N, INPUT_PX, INPUT_PX, 3)`` uint8 from ``(N, H, W, 3)`` or one ``(H, W, 3)`` frame (made ``(1, ...)``)."""
    frames = images[None] if images.ndim == 3 else images
    if frames.shape[1:3] == (INPUT_PX, INPUT_PX):
        return np.ascontiguousarray(frames)
    return np.stack([cv2.resize(frame, (INPUT_PX, INPUT_PX), interpolation=cv2.INTER_AREA) for frame in frames])


PATCH_PX = 4
"""The first layer embeds non-overlapping 4 x 4 patches (a stride-4 convolution): 64 px -> 16 x 16."""
CHANNELS = (32, 64, 64)
"""Channels after the patch embedding and after each of the two 3 x 3 stride-2 convolutions (16 -> 8 -> 4)."""
HIDDEN = 128


class SlotNet(nn.Module):
    """The captioner's network (for training and batches): a 4 x 4 patch embedding, two 3 x 3 stride-2
    convolutions, one hidden layer, one classifier head per slot; ReLU between them.

    Its ``forward`` takes ``(N, INPUT_PX, INPUT_PX, 3)`` uint8 frames and returns ``{slot: (N, values) logits}``.
    About 193,000 parameters. :class:`NumpySlotNet` runs the same weights on one frame at a time.

    :param slots: the heads' slots and their values (the template grammar's).
    """

    def __init__(self, slots: dict[str, tuple[str, ...]] = CAPTION_SLOTS) -> None:
        super().__init__()
        side = INPUT_PX // PATCH_PX // 4
        self.features = nn.Sequential(
            nn.Conv2d(3, CHANNELS[0], PATCH_PX, stride=PATCH_PX),
            nn.ReLU(),
            nn.Conv2d(CHANNELS[0], CHANNELS[1], 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(CHANNELS[1], CHANNELS[2], 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(CHANNELS[2] * side * side, HIDDEN),
            nn.ReLU(),
        )
        self.heads = nn.ModuleDict({name: nn.Linear(HIDDEN, len(values)) for name, values in slots.items()})

    def forward(self, frames: Tensor) -> dict[str, Tensor]:
        x = frames.permute(0, 3, 1, 2).float() / 255.0
        hidden = self.features(x)
        return {name: head(hidden) for name, head in self.heads.items()}


class NumpySlotNet:
    """The network of :class:`SlotNet` on one frame in numpy: each layer one matrix product.

    One frame through torch costs ~1-2 ms of per-operator overhead on this CPU; the same arithmetic
    as a few numpy matrix products takes a fraction of that (``lkbench bench captioner``).

    :param state: the torch network's ``state_dict`` (tensors or arrays).
    """

    def __init__(self, state: dict[str, Any]):
        weights = {name: np.asarray(value, dtype=np.float32) for name, value in state.items()}
        # Convolution kernels (out, in, kh, kw) as (kh * kw * in, out) matrices over NHWC windows.
        self._patch = weights["features.0.weight"].transpose(2, 3, 1, 0).reshape(-1, CHANNELS[0])
        self._patch_bias = weights["features.0.bias"]
        self._convs = [
            (
                weights[f"features.{i}.weight"].transpose(2, 3, 1, 0).reshape(-1, weights[f"features.{i}.bias"].size),
                weights[f"features.{i}.bias"],
            )
            for i in (2, 4)
        ]
        self._hidden = weights["features.7.weight"].T.copy()
        self._hidden_bias = weights["features.7.bias"]
        names = list(CAPTION_SLOTS)
        self._heads = np.concatenate([weights[f"heads.{name}.weight"] for name in names]).T.copy()
        self._heads_bias = np.concatenate([weights[f"heads.{name}.bias"] for name in names])
        self._splits = np.cumsum([len(values) for values in CAPTION_SLOTS.values()])[:-1]

    def logits(self, frame: np.ndarray) -> list[np.ndarray]:
        """The logits of each slot (in :data:`CAPTION_SLOTS` order) for one ``(INPUT_PX, INPUT_PX, 3)`` uint8 frame."""
        side = INPUT_PX // PATCH_PX
        x = frame.astype(np.float32) * np.float32(1 / 255)
        patches = x.reshape(side, PATCH_PX, side, PATCH_PX, 3).transpose(0, 2, 1, 3, 4).reshape(side * side, -1)
        h = np.maximum(patches @ self._patch + self._patch_bias, 0).reshape(side, side, -1)
        for kernel, bias in self._convs:
            padded = np.zeros((h.shape[0] + 2, h.shape[1] + 2, h.shape[2]), np.float32)  # np.pad costs 20x more
            padded[1:-1, 1:-1] = h
            windows = np.lib.stride_tricks.sliding_window_view(padded, (3, 3), axis=(0, 1))[::2, ::2]
            rows, cols = windows.shape[:2]
            # (rows, cols, in, 3, 3) -> (rows * cols, 3 * 3 * in): the kernel matrix's (kh, kw, in) order.
            flat = windows.transpose(0, 1, 3, 4, 2).reshape(rows * cols, -1)
            h = np.maximum(flat @ kernel + bias, 0).reshape(rows, cols, -1)
        hidden = np.maximum(h.transpose(2, 0, 1).reshape(-1) @ self._hidden + self._hidden_bias, 0)  # torch's C, H, W
        return np.split(hidden @ self._heads + self._heads_bias, self._splits)


# ego_lane values a road of this many lanes allows (indices into CAPTION_SLOTS["ego_lane"]): the template
# writes no lane on a one-lane road and no middle lane on a two-lane one.
_EGO_LANES = CAPTION_SLOTS["ego_lane"]
_ALLOWED_EGO_LANES = np.array(
    [
        [
            value == "none" if lanes == 0 else value in ("left", "right") or (value == "middle" and lanes > 1)
            for value in _EGO_LANES
        ]
        for lanes in range(len(CAPTION_SLOTS["lanes"]))
    ]
)


_LANES_SLOT, _EGO_LANE_SLOT = list(CAPTION_SLOTS).index("lanes"), list(CAPTION_SLOTS).index("ego_lane")


def choose_values(logits: list[np.ndarray]) -> np.ndarray:
    """(N, slots) value indices from each slot's (N, values) logits: the most likely value of each slot,
    the ego's lane among those the chosen lane count allows, so every caption is one the template writes."""
    chosen = np.stack([np.argmax(slot, axis=1) for slot in logits], axis=1)
    allowed = _ALLOWED_EGO_LANES[chosen[:, _LANES_SLOT]]
    chosen[:, _EGO_LANE_SLOT] = np.argmax(np.where(allowed, logits[_EGO_LANE_SLOT], -np.inf), axis=1)
    return chosen


def predict(net: SlotNet, images: np.ndarray, batch: int = 512) -> np.ndarray:
    """(N, slots) value indices :func:`choose_values` picks from the torch ``net``'s logits on ``images``
    (N, INPUT_PX, INPUT_PX, 3) of :func:`network_input`, ``batch`` frames per forward pass."""
    rows = []
    with torch.inference_mode():
        for start in range(0, len(images), batch):
            logits = net(torch.from_numpy(images[start : start + batch]))
            rows.append(choose_values([logits[name].numpy() for name in CAPTION_SLOTS]))
    return np.concatenate(rows) if rows else np.zeros((0, len(CAPTION_SLOTS)), np.int64)


def write_weights(folder: Path, net: SlotNet, card: dict[str, Any]) -> None:
    """Write ``net``'s weights (float16) and ``card`` into ``folder``, each file atomically."""
    folder.mkdir(parents=True, exist_ok=True)
    state = {name: tensor.detach().to(torch.float16) for name, tensor in net.state_dict().items()}
    partial = folder / f".{WEIGHTS_FILE}.partial"
    torch.save(state, partial)
    partial.replace(folder / WEIGHTS_FILE)
    write_json(folder / CARD_FILE, card)


def read_weights(folder: Path, view: str = "bev", source: str = "<dict>") -> tuple[SlotNet, dict[str, Any]]:
    """``(network in eval mode, card)`` from a weights folder written by :func:`write_weights` (see :func:`read_card`).

    :raises ModelUnavailableError: when the card does not pass
        :func:`~lkbench.semantic.learned_weights.read_card` or the weights do not load.
    """
    card = read_card(folder, view, source)
    try:
        state = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        net = SlotNet()
        net.load_state_dict({name: tensor.float() for name, tensor in state.items()})
    except (OSError, RuntimeError, ValueError) as exc:
        raise ModelUnavailableError(
            [
                f"{source}: semantic.model: the weights in {str(folder)!r} do not load ({type(exc).__name__}: {exc}) "
                f"(allowed: a folder written by `lkbench captioner train --out DIR`)"
            ]
        ) from None
    return net.eval(), card


class LearnedCaptioner:
    """Captions from the RGB frame alone, in the template grammar, e.g.

    ``two lane road curving sharply left, left lane, car close ahead, night, rain.``

    :param folder: weights written by ``lkbench captioner train``; None = the shipped weights.
    :param view: the scenario's ``camera.view``; weights trained on another view are refused.
    :param source: scenario file, for error lines.
    :raises ModelUnavailableError: when the weights do not load or were trained on another view.
    """

    name = "learned"
    vocabulary: Vocabulary = TEMPLATE_VOCABULARY
    reads_scene = False

    def __init__(self, folder: Path | str | None = None, view: str = "bev", source: str = "<dict>"):
        self.folder = SHIPPED_FOLDER if folder is None else Path(folder)
        self.net, self.card = read_weights(self.folder, view, source)
        self._single = NumpySlotNet({name: tensor.numpy() for name, tensor in self.net.state_dict().items()})
        self._values = list(CAPTION_SLOTS.values())

    def key(self, image: np.ndarray, scene: SceneFacts | None) -> Hashable:
        return image_key(image)

    def slots(self, images: np.ndarray) -> list[dict[str, str]]:
        """The predicted value of every slot, for each of ``(N, H, W, 3)`` frames (or one ``(H, W, 3)``).

        One frame goes through :class:`NumpySlotNet`, a batch through the torch network.
        """
        if images.ndim == 3:
            chosen = choose_values([row[None] for row in self._single.logits(network_input(images)[0])])
        else:
            chosen = predict(self.net, network_input(images))
        return [{name: values[int(i)] for name, values, i in zip(CAPTION_SLOTS, self._values, row)} for row in chosen]

    def caption(self, image: np.ndarray, scene: SceneFacts | None = None) -> str:
        """The caption of this frame; ``scene`` is never read (the environment passes None)."""
        return caption_text(slot_phrases(self.slots(image)[0]))
