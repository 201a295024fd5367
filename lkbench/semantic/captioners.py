"""Captioners: one interface, a camera frame and the scene's facts in, one caption out; the factory.

- ``template`` (:mod:`lkbench.semantic.template`, the offline default) writes what a good captioner
  would say of the frame, from the simulator's ground truth, in a small fixed grammar.
- ``blip`` (:mod:`lkbench.semantic.blip`) runs transformers' ``BlipForConditionalGeneration`` on the RGB frame.
- ``learned`` (:mod:`lkbench.semantic.learned`) predicts the template's slots from the RGB frame
  alone with a small network shipped in the package, and writes them in the template's words.

Each captioner names a cache key for its input (:meth:`Captioner.key`): the frame's content for
``blip`` and ``learned``, the template's phrase choices for ``template`` (two scenes that read the
same share a key). :func:`build_captioner` builds the one a scenario's ``semantic`` section asks for.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Protocol

import numpy as np
from pydantic import ValidationError

from lkbench.scenario import Scenario, ScenarioError, Semantic, format_errors
from lkbench.semantic.blip import BlipCaptioner
from lkbench.semantic.learned_weights import learned_folder
from lkbench.semantic.models import resolve_device
from lkbench.semantic.template import TemplateCaptioner
from lkbench.semantic.vocabulary import Vocabulary
from lkbench.sensors.scene import SceneFacts

__all__ = ["Captioner", "build_captioner", "with_captioner"]


class Captioner(Protocol):
    """Writes one caption of a frame; ``vocabulary`` turns its captions into token ids.

    ``reads_scene``: whether it reads the scene's facts; when False it is given None for ``scene``
    and the environment builds no facts for it.
    """

    name: str
    vocabulary: Vocabulary
    reads_scene: bool

    def key(self, image: np.ndarray, scene: SceneFacts | None) -> Hashable:
        """What the caption depends on, as a cache key: equal keys give equal captions."""

    def caption(self, image: np.ndarray, scene: SceneFacts | None) -> str:
        """The caption of this frame (``image`` is ``(H, W, 3)`` uint8 RGB)."""


def build_captioner(settings: Semantic, source: str = "<dict>", view: str = "bev") -> Captioner:
    """The captioner a scenario's ``semantic`` section asks for (weights load here, failing early).

    :param view: the scenario's ``camera.view``, which the ``learned`` captioner's weights must be trained on.
    """
    if settings.captioner == "template":
        return TemplateCaptioner()
    if settings.captioner == "learned":
        from lkbench.semantic.learned import LearnedCaptioner  # torch: only for the scenarios that use it

        return LearnedCaptioner(learned_folder(settings.model), view, source)
    device = resolve_device(settings.device, source)
    return BlipCaptioner(settings.model, settings.prompt, settings.max_new_tokens, device, source)


def with_captioner(scenario: Scenario, captioner: str, model: str | None = None) -> Scenario:
    """``scenario`` with ``semantic.captioner`` (and, if given, ``semantic.model``) replaced, validated.

    For command-line overrides such as ``lkbench run --captioner blip``; nothing is loaded here.
    :raises ScenarioError: on a captioner name that does not exist (one ``--captioner: ...`` line).
    """
    update = {"captioner": captioner, **({"model": model} if model is not None else {})}
    try:
        semantic = Semantic.model_validate({**scenario.semantic.model_dump(), **update})
    except ValidationError as exc:
        lines = format_errors(exc, "--captioner", Semantic)
        raise ScenarioError([line.replace("--captioner: captioner: ", "--captioner: ", 1) for line in lines]) from None
    return scenario.model_copy(update={"semantic": semantic})
