"""The ``learned`` captioner: a small CNN that reads the camera frame, and only the frame.

It predicts one value per slot of the template grammar (:data:`~lkbench.semantic.captioners.CAPTION_SLOTS`:
lane count, road shape, the ego's lane, the leader, traffic beside, guardrails, lighting, weather,
wear) and writes them out as the template captioner would, in its closed vocabulary, so the policy
side sees the same kind of tokens. It is trained on frames labelled by the template captioner
(``lkbench captioner train``, :mod:`lkbench.semantic.captioner_training`); the weights trained here
ship inside the package (:data:`SHIPPED_FOLDER`, about 0.4 MB), so it works offline after
``pip install``.

A weights folder holds ``weights.pt`` (the network's state dict, float16) and ``card.json``
(what it was trained on, how, and its held-out accuracy).
"""

from __future__ import annotations

import json
from collections.abc import Hashable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lkbench.semantic.captioners import CAPTION_SLOTS, TEMPLATE_VOCABULARY, caption_text, slot_phrases
from lkbench.semantic.frames import image_key
from lkbench.semantic.models import ModelUnavailableError
from lkbench.semantic.vocabulary import Vocabulary
from lkbench.sensors.scene import SceneFacts

__all__ = [
    "INPUT_PX",
    "SHIPPED_FOLDER",
    "WEIGHTS_FILE",
    "CARD_FILE",
    "LearnedCaptioner",
    "build_slot_net",
    "network_input",
    "learned_folder",
    "read_card",
    "read_weights",
    "write_weights",
]

INPUT_PX = 64
"""The network reads frames resized (area-averaged) to this many pixels square."""
SHIPPED_FOLDER = Path(__file__).with_name("learned_captioner")
"""The weights trained for lkbench's bird's-eye camera, installed with the package."""
WEIGHTS_FILE, CARD_FILE = "weights.pt", "card.json"


def network_input(images: np.ndarray) -> np.ndarray:
    """``(N, INPUT_PX, INPUT_PX, 3)`` uint8 from ``(N, H, W, 3)`` or one ``(H, W, 3)`` frame (made ``(1, ...)``)."""
    frames = images[None] if images.ndim == 3 else images
    if frames.shape[1:3] == (INPUT_PX, INPUT_PX):
        return np.ascontiguousarray(frames)
    return np.stack([cv2.resize(frame, (INPUT_PX, INPUT_PX), interpolation=cv2.INTER_AREA) for frame in frames])


def build_slot_net(slots: dict[str, tuple[str, ...]] = CAPTION_SLOTS) -> Any:
    """The captioner's network: four strided convolutions, one hidden layer, one classifier head per slot.

    Its ``forward`` takes ``(N, INPUT_PX, INPUT_PX, 3)`` uint8 frames and returns ``{slot: (N, values) logits}``.
    About 197,000 parameters: 64 px -> 32 -> 16 -> 8 -> 4 (16, 32, 64, 64 channels) -> 128 -> heads.
    """
    import torch
    from torch import nn

    class SlotNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            channels = (3, 16, 32, 64, 64)
            layers: list[nn.Module] = []
            for i, (inputs, outputs) in enumerate(zip(channels[:-1], channels[1:])):
                kernel = 5 if i == 0 else 3
                layers += [nn.Conv2d(inputs, outputs, kernel, stride=2, padding=kernel // 2), nn.ReLU()]
            side = INPUT_PX // 2 ** (len(channels) - 1)
            self.features = nn.Sequential(*layers, nn.Flatten(), nn.Linear(channels[-1] * side * side, 128), nn.ReLU())
            self.heads = nn.ModuleDict({name: nn.Linear(128, len(values)) for name, values in slots.items()})

        def forward(self, frames: torch.Tensor) -> dict[str, torch.Tensor]:
            x = frames.permute(0, 3, 1, 2).float() / 255.0
            hidden = self.features(x)
            return {name: head(hidden) for name, head in self.heads.items()}

    return SlotNet()


def write_weights(folder: Path, net: Any, card: dict[str, Any]) -> None:
    """Write ``net``'s weights (float16) and ``card`` into ``folder``, each file atomically."""
    import torch

    from lkbench.atomic import write_json

    folder.mkdir(parents=True, exist_ok=True)
    state = {name: tensor.detach().to(torch.float16) for name, tensor in net.state_dict().items()}
    partial = folder / f".{WEIGHTS_FILE}.partial"
    torch.save(state, partial)
    partial.replace(folder / WEIGHTS_FILE)
    write_json(folder / CARD_FILE, card)


def learned_folder(model: str) -> Path:
    """The weights folder ``semantic.model`` names for ``captioner: learned``: left at its default (a BLIP
    id, which means nothing here) it is :data:`SHIPPED_FOLDER`, else the folder itself."""
    from lkbench.scenario import Semantic

    return SHIPPED_FOLDER if model == Semantic.model_fields["model"].default else Path(model).expanduser()


def read_card(folder: Path, view: str, source: str = "<dict>") -> dict[str, Any]:
    """The card of a weights folder, checked without loading the weights: both files there, the card
    readable, its slots this lkbench's template grammar, and trained on camera view ``view``.

    :raises ModelUnavailableError: naming what is wrong and what to do.
    """

    def unavailable(why: str) -> ModelUnavailableError:
        return ModelUnavailableError(
            [
                f"{source}: semantic.model: {str(folder)!r} is not a learned captioner for this scenario: {why} "
                f"(allowed: a folder written by `lkbench captioner train --view {view} --out DIR`, or semantic.model "
                f"left at its default: the weights shipped with lkbench, trained on the bev camera)"
            ]
        )

    if not (folder / WEIGHTS_FILE).is_file() or not (folder / CARD_FILE).is_file():
        raise unavailable(f"no {WEIGHTS_FILE} and {CARD_FILE} there")
    try:
        card = json.loads((folder / CARD_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise unavailable(f"its {CARD_FILE} does not read ({type(exc).__name__}: {exc})") from None
    if {name: tuple(values) for name, values in card.get("slots", {}).items()} != CAPTION_SLOTS:
        raise unavailable("its slots are not this lkbench's template grammar (retrain it)")
    if card.get("view") != view:
        raise unavailable(f"it was trained on the {card.get('view')!r} camera, not {view!r}")
    return card


def read_weights(folder: Path, view: str = "bev", source: str = "<dict>") -> tuple[Any, dict[str, Any]]:
    """``(network in eval mode, card)`` from a weights folder written by :func:`write_weights` (see :func:`read_card`).

    :raises ModelUnavailableError: when the card does not pass :func:`read_card` or the weights do not load.
    """
    import torch

    card = read_card(folder, view, source)
    try:
        state = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        net = build_slot_net()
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

    :param folder: weights written by ``lkbench captioner train``; None = :data:`SHIPPED_FOLDER`.
    :param view: the scenario's ``camera.view``; weights trained on another view are refused.
    :param source: scenario file, for error lines.
    :raises ModelUnavailableError: when the weights do not load or were trained on another view.
    """

    name = "learned"
    vocabulary: Vocabulary = TEMPLATE_VOCABULARY
    reads_scene = False

    def __init__(self, folder: Path | str | None = None, view: str = "bev", source: str = "<dict>"):
        import torch

        self.folder = SHIPPED_FOLDER if folder is None else Path(folder)
        self.net, self.card = read_weights(self.folder, view, source)
        self._torch = torch
        self._values = list(CAPTION_SLOTS.values())

    def key(self, image: np.ndarray, scene: SceneFacts | None) -> Hashable:
        return image_key(image)

    def slots(self, images: np.ndarray) -> list[dict[str, str]]:
        """The predicted value of every slot, for each of ``(N, H, W, 3)`` frames (or one ``(H, W, 3)``)."""
        frames = self._torch.from_numpy(network_input(images))
        with self._torch.inference_mode():
            logits = self.net(frames)
        chosen = [logits[name].argmax(dim=1).tolist() for name in CAPTION_SLOTS]
        return [
            {name: values[picks[i]] for name, values, picks in zip(CAPTION_SLOTS, self._values, chosen)}
            for i in range(frames.shape[0])
        ]

    def caption(self, image: np.ndarray, scene: SceneFacts | None = None) -> str:
        """The caption of this frame; ``scene`` is never read (the environment passes None)."""
        return caption_text(slot_phrases(self.slots(image)[0]))
