"""The semantic channel: captions of the camera frame as an observation, and a VLM safety score.

- Captioners: :mod:`~lkbench.semantic.template` (the template grammar, and the offline ``template``
  captioner from ground truth), :mod:`~lkbench.semantic.blip` and :mod:`~lkbench.semantic.learned`
  (offline, from the frame; trained by :mod:`lkbench.captioner_training`); the interface and the
  factory above them: :mod:`~lkbench.semantic.captioners`.
- :mod:`~lkbench.semantic.channel`: caption -> tokens or embedding, cadence, cache, the sensors.
- :mod:`~lkbench.semantic.safety`: ``template`` and ``blip-itm`` safety scorers, ``info['safety_p']``.
- :mod:`~lkbench.semantic.models`: offline loading of BLIP, :class:`ModelUnavailableError`;
  :mod:`~lkbench.semantic.availability`: what a scenario's settings need, checked before anything loads.

Nothing heavy is imported here: transformers loads only when a BLIP model is built.
"""

from lkbench.semantic.availability import check_semantic
from lkbench.semantic.captioners import build_captioner, with_captioner
from lkbench.semantic.channel import SEMANTIC_KEY, SEMANTIC_MIRROR_KEY, SemanticSensor, semantic_sensors
from lkbench.semantic.models import ModelUnavailableError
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
