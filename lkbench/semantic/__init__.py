"""The semantic channel: captions of the camera frame as an observation, and a VLM safety score.

- :mod:`~lkbench.semantic.captioners`: ``template`` (offline, from ground truth), ``blip`` and ``learned``
  (:mod:`~lkbench.semantic.learned`, offline, from the frame; trained by :mod:`~lkbench.semantic.captioner_training`).
- :mod:`~lkbench.semantic.channel`: caption -> tokens or embedding, cadence, cache, the sensors.
- :mod:`~lkbench.semantic.safety`: ``template`` and ``blip-itm`` safety scorers, ``info['safety_p']``.
- :mod:`~lkbench.semantic.models`: offline loading of BLIP, :class:`ModelUnavailableError`.

Nothing heavy is imported here: transformers loads only when a BLIP model is built.
"""

from lkbench.semantic.captioners import build_captioner, with_captioner
from lkbench.semantic.channel import SEMANTIC_KEY, SEMANTIC_MIRROR_KEY, SemanticSensor, semantic_sensors
from lkbench.semantic.models import ModelUnavailableError, check_semantic
from lkbench.semantic.safety import SafetySensor, safety_sensor

__all__ = [
    "ModelUnavailableError",
    "SEMANTIC_KEY",
    "SEMANTIC_MIRROR_KEY",
    "SafetySensor",
    "SemanticSensor",
    "build_captioner",
    "check_semantic",
    "safety_sensor",
    "semantic_sensors",
    "with_captioner",
]
