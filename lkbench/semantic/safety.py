"""VLM safety scorers: p(s) in [0, 1], how safe the scene looks (the VL-SAFE-style agent's gate).

- ``blip-itm``: transformers' ``BlipForImageTextRetrieval`` matches the camera frame against the
  VL-SAFE prompt pair (:data:`SAFE_PROMPT`, :data:`UNSAFE_PROMPT`, naming the ego's colour in our
  renderer). For each prompt the ITM head gives logits (no match, match); their difference m is the
  match log-odds, and p = softmax(m_safe, m_unsafe)[safe] = sigmoid(m_safe - m_unsafe).
- ``template``: offline, a smooth function of ground-truth risk, :func:`template_safety`.

Scores follow the channel's cadence and cache (:class:`~lkbench.semantic.channel.CadencedStream`);
:class:`SafetySensor` reports them as ``info['safety_p']`` and adds no observation entry.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import Protocol

import numpy as np

from lkbench.scenario import Scenario, Semantic, SensorSettings
from lkbench.semantic.channel import CadencedStream, LruCache, RefreshCounts
from lkbench.semantic.frames import image_key
from lkbench.semantic.models import load_blip, resolve_device
from lkbench.sensors.camera import EGO_COLOUR_NAME
from lkbench.sensors.scene import SceneFacts
from lkbench.sensors.suite import EgoState, Measurements

__all__ = [
    "SafetyScorer",
    "TemplateSafety",
    "BlipItmSafety",
    "SafetySensor",
    "build_safety_scorer",
    "safety_sensor",
    "template_safety",
    "safety_prompts",
    "SAFE_PROMPT",
    "UNSAFE_PROMPT",
    "OFFSET_HALF_FRACTION",
    "TTC_HALF_S",
    "LIDAR_HALF_M",
]

SAFE_PROMPT = "{colour} vehicle is driving safely with no car accidents."
UNSAFE_PROMPT = "The {colour} car is deviating from its trajectory, driving off the road, or encountering an accident."
"""VL-SAFE's prompt pair ("red" there is the ego's colour in their renderer; ours fills ``{colour}``)."""
OFFSET_HALF_FRACTION = 0.5
"""The lane factor is 1/2 where |offset| is this fraction of half the lane width (1 m on a 4 m lane)."""
TTC_HALF_S = 3.0
"""The leader factor is 1/2 at this time to collision."""
LIDAR_HALF_M = 1.5
"""The LiDAR factor is 1/2 at this shortest range (next to a kerb 3 m away it is 0.98)."""


def safety_prompts(colour: str = EGO_COLOUR_NAME) -> tuple[str, str]:
    """The (safe, unsafe) prompts for an ego car of ``colour``."""
    return SAFE_PROMPT.format(colour=colour), UNSAFE_PROMPT.format(colour=colour)


def template_safety(
    offset_m: float, lane_width_m: float, gap_m: float, closing_mps: float, lidar_min_m: float
) -> float:
    """p = p_lane * p_leader * p_lidar, each a smooth factor in (0, 1] falling with its risk.

    - p_lane = 1 / (1 + (offset / d_half)^4), d_half = OFFSET_HALF_FRACTION * lane_width / 2;
    - p_leader = 1 / (1 + (TTC_HALF_S / ttc)^2), ttc = gap / closing speed (1 when not closing in);
    - p_lidar = 1 / (1 + (LIDAR_HALF_M / lidar_min)^6).

    Even powers and the squared positive part of the closing speed keep p differentiable everywhere.
    """
    d_half_m = OFFSET_HALF_FRACTION * lane_width_m / 2.0
    p_lane = 1.0 / (1.0 + (offset_m / d_half_m) ** 4)
    urgency = TTC_HALF_S * max(closing_mps, 0.0) / max(gap_m, 1e-3) if math.isfinite(gap_m) else 0.0
    p_leader = 1.0 / (1.0 + urgency**2)
    p_lidar = 1.0 / (1.0 + (LIDAR_HALF_M / max(lidar_min_m, 1e-3)) ** 6)
    return p_lane * p_leader * p_lidar


class SafetyScorer(Protocol):
    """Scores how safe the scene of one frame looks."""

    name: str

    def key(self, image: np.ndarray, scene: SceneFacts) -> Hashable:
        """What the score depends on, as a cache key."""

    def score(self, image: np.ndarray, scene: SceneFacts) -> float:
        """p(s) in [0, 1]: 1 = safe."""


class TemplateSafety:
    """The offline scorer: :func:`template_safety` of the scene's ground truth."""

    name = "template"

    def key(self, image: np.ndarray, scene: SceneFacts) -> Hashable:
        return scene.offset_m, scene.lane_width_m, scene.leader_gap_m, scene.leader_closing_mps, scene.lidar_min_m

    def score(self, image: np.ndarray, scene: SceneFacts) -> float:
        return template_safety(
            scene.offset_m, scene.lane_width_m, scene.leader_gap_m, scene.leader_closing_mps, scene.lidar_min_m
        )


class BlipItmSafety:
    """BLIP image-text matching of the frame against the safe and unsafe prompts.

    The image is encoded once and cross-attended by both prompts in one batch (the model's own
    ``forward`` would encode it twice).

    :param model: a local folder or a model id in the Hugging Face cache (never downloaded).
    :param device: ``cpu`` or ``cuda`` (resolved already).
    :param colour: the ego car's colour in the frame, named in the prompts.
    :raises ModelUnavailableError: when the weights are not available offline.
    """

    name = "blip-itm"

    def __init__(self, model: str, device: str = "cpu", source: str = "<dict>", colour: str = EGO_COLOUR_NAME):
        import torch
        from transformers import BlipForImageTextRetrieval

        self._processor, self._model = load_blip(
            BlipForImageTextRetrieval, model, device, "semantic.safety_model", source
        )
        self._torch = torch
        self.device = device
        self.prompts = safety_prompts(colour)
        self._text = self._processor.tokenizer(list(self.prompts), padding=True, return_tensors="pt").to(device)

    def key(self, image: np.ndarray, scene: SceneFacts) -> Hashable:
        return image_key(image)

    def match_logits(self, image: np.ndarray):
        """(2, 2) ITM logits (no match, match) of the safe and unsafe prompts against ``image``."""
        torch, model = self._torch, self._model
        pixels = self._processor(images=image, return_tensors="pt").pixel_values.to(self.device, dtype=model.dtype)
        with torch.inference_mode():
            image_embeds = model.vision_model(pixel_values=pixels).last_hidden_state.expand(2, -1, -1)
            image_mask = torch.ones(image_embeds.shape[:-1], dtype=torch.long, device=self.device)
            text = model.text_encoder(
                input_ids=self._text.input_ids,
                attention_mask=self._text.attention_mask,
                encoder_hidden_states=image_embeds,
                encoder_attention_mask=image_mask,
            ).last_hidden_state
            return model.itm_head(text[:, 0, :]).float()

    def score(self, image: np.ndarray, scene: SceneFacts) -> float:
        logits = self.match_logits(image)
        log_odds = logits[:, 1] - logits[:, 0]
        return float(self._torch.sigmoid(log_odds[0] - log_odds[1]))


def build_safety_scorer(settings: Semantic, source: str = "<dict>") -> SafetyScorer:
    """The scorer a scenario's ``semantic.safety_scorer`` asks for (BLIP weights load here, failing early)."""
    if settings.safety_scorer == "template":
        return TemplateSafety()
    return BlipItmSafety(settings.safety_model, resolve_device(settings.device, source), source)


class SafetySensor:
    """Adds ``info['safety_p']``, the scorer's p(s) under the channel's cadence and cache; no observation entry.

    :param scorer: the safety scorer.
    :param every_k_steps: refresh at reset and every K-th step, reuse in between.
    :param cache_size: entries of its LRU cache (by the scorer's key).
    """

    key: str | None = None
    reads_scene = True

    def __init__(self, scorer: SafetyScorer, every_k_steps: int, cache_size: int):
        self.scorer = scorer
        self._stream: CadencedStream[float] = CadencedStream(
            every_k_steps, LruCache(cache_size), scorer.key, scorer.score
        )
        self.safety_p = 1.0

    @property
    def counts(self) -> RefreshCounts:
        return self._stream.counts

    def space(self) -> None:
        return None

    def observe(self, ego: EgoState, measured: Measurements) -> None:
        self.safety_p = float(self._stream.update(measured))

    def reset(self) -> None:
        self._stream.reset()

    def info(self) -> dict[str, float]:
        return {"safety_p": self.safety_p}


def safety_sensor(scenario: Scenario | SensorSettings) -> SafetySensor:
    """The scenario's safety scorer as a sensor: add it to any sensor list to get ``info['safety_p']``.

    :raises ModelUnavailableError: when ``blip-itm`` weights are not available offline.
    """
    settings = scenario.semantic
    return SafetySensor(build_safety_scorer(settings, scenario.source), settings.every_k_steps, settings.cache_size)
