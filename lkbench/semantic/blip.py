"""The ``blip`` captioner: transformers' ``BlipForConditionalGeneration`` on the RGB frame.

Greedy and short; the conditional prompt (if any) is cut from the caption. Its cache key is the
frame's content. The weights load offline only (:func:`~lkbench.semantic.models.load_blip`).
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from lkbench.semantic.frames import image_key
from lkbench.semantic.models import load_blip
from lkbench.semantic.vocabulary import TokenizerVocabulary, Vocabulary
from lkbench.sensors.scene import SceneFacts

__all__ = ["BlipCaptioner"]


class BlipCaptioner:
    """BLIP captions of the RGB frame (transformers' ``BlipForConditionalGeneration`` + ``BlipProcessor``).

    :param model: a local folder or a model id in the Hugging Face cache (never downloaded).
    :param prompt: conditional prompt ('' = unconditional); BLIP's output starts with it, so it is cut.
    :param max_new_tokens: most tokens generated; greedy decoding (one beam, no sampling), the fast choice.
    :param device: ``cpu`` or ``cuda`` (resolved already, see :func:`~lkbench.semantic.models.resolve_device`).
    :param source: scenario file, for error lines.
    :raises ModelUnavailableError: when the weights are not available offline.
    """

    name = "blip"
    reads_scene = False

    def __init__(
        self, model: str, prompt: str = "", max_new_tokens: int = 20, device: str = "cpu", source: str = "<dict>"
    ):
        import torch
        from transformers import BlipForConditionalGeneration

        self._processor, self._model = load_blip(BlipForConditionalGeneration, model, device, "semantic.model", source)
        self._torch = torch
        self.device = device
        self.max_new_tokens = max_new_tokens
        self.vocabulary: Vocabulary = TokenizerVocabulary(self._processor.tokenizer)
        # BLIP's generate() starts the decoder with [DEC] + the prompt's ids without the final [SEP]
        # ([DEC] alone when there is no prompt): that many leading ids of the output are not caption.
        prompt_ids = self._processor.tokenizer(prompt, return_tensors="pt").input_ids.to(device) if prompt else None
        self._prompt_ids = prompt_ids
        self._skip = prompt_ids.shape[1] - 1 if prompt_ids is not None else 1

    def key(self, image: np.ndarray, scene: SceneFacts | None) -> Hashable:
        return image_key(image)

    def caption(self, image: np.ndarray, scene: SceneFacts | None) -> str:
        pixels = self._processor(images=image, return_tensors="pt").pixel_values
        pixels = pixels.to(self.device, dtype=self._model.dtype)
        prompt = None if self._prompt_ids is None else self._prompt_ids.clone()  # generate() writes into it
        with self._torch.inference_mode():
            out = self._model.generate(
                pixel_values=pixels, input_ids=prompt, max_new_tokens=self.max_new_tokens, num_beams=1, do_sample=False
            )
        return self._processor.tokenizer.decode(out[0, self._skip :], skip_special_tokens=True).strip()
