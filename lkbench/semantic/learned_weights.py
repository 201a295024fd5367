"""Where the ``learned`` captioner's weights live and what their card says, read without torch.

A weights folder holds ``weights.pt`` (the network's state dict, float16) and ``card.json`` (what it was
trained on, how, and its held-out accuracy). Checking a scenario (:mod:`lkbench.semantic.availability`)
reads the card alone, so it stays as light as the rest of planning a run; the network itself is
:mod:`lkbench.semantic.learned`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lkbench.scenario import Semantic
from lkbench.semantic.models import ModelUnavailableError
from lkbench.semantic.template import CAPTION_SLOTS

__all__ = ["SHIPPED_FOLDER", "WEIGHTS_FILE", "CARD_FILE", "learned_folder", "read_card"]

SHIPPED_FOLDER = Path(__file__).with_name("learned_captioner")
"""The weights trained for lkbench's bird's-eye camera, installed with the package."""
WEIGHTS_FILE, CARD_FILE = "weights.pt", "card.json"


def learned_folder(model: str) -> Path:
    """The weights folder ``semantic.model`` names for ``captioner: learned``: left at its default (a BLIP
    id, which means nothing here) it is :data:`SHIPPED_FOLDER`, else the folder itself."""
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
