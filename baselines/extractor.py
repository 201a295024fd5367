"""The paper's fused multimodal feature extractor for stable-baselines3's ``MultiInputPolicy``.

One branch per observation key, concatenated and mapped to 128 features (the authors' network, as
their published code builds it):

- ``image`` uint8 ``(C, H, W)``: Conv(C->32, k3 s2 p1), Conv(32->64, k3 s2 p1), Conv(64->64, k3 s2
  p1), ReLU after each, flatten: ``64 * ceil(H/8) * ceil(W/8)`` features (any image size);
- ``lidar`` ``(B,)``: Linear(B, 64), ReLU;
- ``pid`` ``(1,)``: Linear(1, 16), ReLU;
- ``semantic`` int token ids ``(L,)``: Embedding(vocab, 32) -> flatten -> Linear(L*32, 64), ReLU, with
  vocab = the Box's high + 1 (the authors learn ``Embedding(30522, 32)`` from scratch);
- ``semantic`` float ``(D,)`` (the ``embedding`` encoding): Linear(D, 64), ReLU;

then ``Linear(sum of widths, 128), ReLU``. Only the branches of the keys present are built, which
is how the paper's ablations are made: ``ppo-pid`` observes no ``semantic``, ``ppo`` neither
``semantic`` nor ``pid``. ``semantic_mirror`` (the mirrored frame's tokens, needed only by the
mirror augmentation) is ignored; any other key is refused, so that no sensor is silently unused
(name it in ``ignored_keys`` to drop it on purpose).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from baselines.augmentation import SEMANTIC_MIRROR_KEY

__all__ = ["FusedExtractor", "BRANCH_KEYS", "FEATURES_DIM", "FUSED_ADAM", "FP32_TRAINING_LAYOUT"]

BRANCH_KEYS = ("image", "lidar", "pid", "semantic")
"""The keys the extractor has a branch for, in the order their features are concatenated."""
FEATURES_DIM = 128
"""Width of the fused features handed to the policy and value heads (the authors' value)."""
FUSED_ADAM = {"fused": True}
"""Adam keyword arguments of every learner over this extractor: torch's fused Adam, a single kernel for
all parameters (0.48 against 1.96 ms a step for this network's parameters on one CPU thread)."""
FP32_TRAINING_LAYOUT = th.channels_last
"""Memory layout of the fp32 CNN while it trains (``module.training``): oneDNN's fp32 convolutions and
their backward run 1.15-1.3x faster channels-last on an AVX2 CPU (``lkbench bench train``). Evaluation
and rollouts (``eval`` mode) keep torch's default layout, so a trained model drives as it always has."""
TOKEN_EMBEDDING_DIM = 32
"""Width of each token's learned embedding (the authors' ``Embedding(30522, 32)``)."""


def _box(observation_space: spaces.Dict, key: str, ndim: int) -> spaces.Box:
    """The ``Box`` space of ``key``, refusing any other space or number of axes."""
    space = observation_space[key]
    if not isinstance(space, spaces.Box) or len(space.shape) != ndim:
        raise ValueError(f"FusedExtractor: observation {key!r} must be a {ndim}-D Box, got {space}")
    return space


def _image_branch(space: spaces.Box) -> tuple[nn.Module, int]:
    """The CNN of a channel-first image space and its flattened output width (by a dummy forward)."""
    channels = space.shape[0]
    # In-place ReLUs: the convolutions' backward reads their inputs, not their outputs, so each activation can
    # overwrite its convolution's output, sparing a 4-27 MB tensor a layer at batch 128 (the same numbers, bit
    # for bit; the update about 10 % faster on an AVX2 CPU, `lkbench bench train`).
    cnn = nn.Sequential(
        nn.Conv2d(channels, 32, kernel_size=3, stride=2, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(32, 64, kernel_size=3, stride=2, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(64, 64, kernel_size=3, stride=2, padding=1),
        nn.ReLU(inplace=True),
        nn.Flatten(),
    )
    with th.no_grad():
        width = cnn(th.zeros(1, *space.shape)).shape[1]
    return cnn, width


class _TokenBranch(nn.Module):
    """Token ids ``(N, L)`` -> ``(N, 64)``; the ids arrive as floats (SB3 casts every Box), exact below 2**24."""

    def __init__(self, vocab_size: int, length: int):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, TOKEN_EMBEDDING_DIM)
        self.linear = nn.Sequential(nn.Flatten(), nn.Linear(length * TOKEN_EMBEDDING_DIM, 64), nn.ReLU())

    def forward(self, tokens: th.Tensor) -> th.Tensor:
        return self.linear(self.embedding(tokens.long()))


def _semantic_branch(space: spaces.Box) -> tuple[nn.Module, int]:
    """Embedding of integer token ids (vocabulary = Box high + 1), or a linear layer on a float vector."""
    if np.issubdtype(space.dtype, np.integer):
        if np.any(space.low != 0):
            raise ValueError(f"FusedExtractor: 'semantic' token ids must start at 0, got low={space.low.min()}")
        return _TokenBranch(int(space.high.max()) + 1, space.shape[0]), 64
    return nn.Sequential(nn.Linear(space.shape[0], 64), nn.ReLU()), 64


def _branch(observation_space: spaces.Dict, key: str) -> tuple[nn.Module, int]:
    """The branch of one observation key and the width of its output features."""
    if key == "image":
        return _image_branch(_box(observation_space, key, 3))
    if key == "lidar":
        return nn.Sequential(nn.Linear(_box(observation_space, key, 1).shape[0], 64), nn.ReLU()), 64
    if key == "pid":
        return nn.Sequential(nn.Linear(_box(observation_space, key, 1).shape[0], 16), nn.ReLU()), 16
    return _semantic_branch(_box(observation_space, key, 1))


def _lay_out(cnn: nn.Module, layout: th.memory_format) -> None:
    """Store the CNN's convolution weights in ``layout``, in place: optimisers keep the same Parameters."""
    for conv in cnn.modules():
        if isinstance(conv, nn.Conv2d):
            conv.weight.data = conv.weight.data.contiguous(memory_format=layout)


class FusedExtractor(BaseFeaturesExtractor):
    """Camera CNN + LiDAR, PID and semantic branches, fused to ``features_dim`` = 128 features.

    :param observation_space: the environment's ``Dict`` space; at least one of ``image``,
        ``lidar``, ``pid``, ``semantic``. ``image`` is channel-first uint8 ``(C, H, W)`` of any
        size (stable-baselines3 scales it to [0, 1]); ``semantic`` is either int token ids
        ``(L,)`` in ``[0, vocab - 1]`` or a float embedding ``(D,)``.
    :param ignored_keys: keys to leave unused; ``semantic_mirror`` by default (it serves the
        mirror augmentation, not the policy). Keys neither known nor ignored raise ``ValueError``.
    :param precision: ``fp32``, or ``bf16``: the branches and the fusion run under bfloat16 autocast
        with a channels-last CNN (:mod:`baselines.precision`); the features returned are fp32 either way.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        ignored_keys: Sequence[str] = (SEMANTIC_MIRROR_KEY,),
        precision: Literal["fp32", "bf16"] = "fp32",
    ):
        unknown = sorted(set(observation_space.spaces) - set(BRANCH_KEYS) - set(ignored_keys))
        if unknown:
            raise ValueError(
                f"FusedExtractor: no branch for observation keys {unknown} (branches: {list(BRANCH_KEYS)}; "
                f"ignored: {list(ignored_keys)}); pass features_extractor_kwargs=dict(ignored_keys=[...]) to drop them"
            )
        present = tuple(key for key in BRANCH_KEYS if key in observation_space.spaces)
        if not present:
            raise ValueError(f"FusedExtractor: the observation has none of the keys {list(BRANCH_KEYS)}")
        super().__init__(observation_space, features_dim=FEATURES_DIM)

        self.extractors = nn.ModuleDict()
        total = 0
        for key in present:
            self.extractors[key], width = _branch(observation_space, key)
            total += width
        self.fusion = nn.Sequential(nn.Linear(total, FEATURES_DIM), nn.ReLU())
        self.precision: Literal["fp32", "bf16"] = "fp32"
        self.set_precision(precision)

    def set_precision(self, precision: Literal["fp32", "bf16"]) -> None:
        """Run from now on in ``precision`` (the weights stay fp32; only the CNN's memory layout changes)."""
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"FusedExtractor: precision {precision!r} (allowed: fp32, bf16)")
        self.precision = precision
        # oneDNN's bf16 convolutions are fastest on channels-last weights and inputs. The weights are
        # laid out so on the first bf16 forward, not here: stable-baselines3 initialises them (with
        # views that need torch's default layout) after this constructor. fp32 keeps the default.
        self._channels_last_pending = precision == "bf16" and "image" in self.extractors
        self._layout = th.contiguous_format
        if precision == "fp32" and "image" in self.extractors:
            _lay_out(self.extractors["image"], th.contiguous_format)

    def _fp32_layout(self, observations: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
        """The CNN's weights in :data:`FP32_TRAINING_LAYOUT` while training, in the default layout otherwise
        (moved only when the mode changes), and the image in the same layout."""
        layout = FP32_TRAINING_LAYOUT if self.training else th.contiguous_format
        if layout != self._layout:
            _lay_out(self.extractors["image"], layout)
            self._layout = layout
        if layout == th.contiguous_format:
            return observations
        return {**observations, "image": observations["image"].contiguous(memory_format=layout)}

    @property
    def branches(self) -> tuple[str, ...]:
        """The observation keys with a branch, in concatenation order (e.g. ``('image', 'lidar')``)."""
        return tuple(self.extractors.keys())

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        """Preprocessed observations (batch first) -> ``(N, 128)`` fused fp32 features."""
        if self.precision == "fp32":
            if "image" in self.extractors:
                observations = self._fp32_layout(observations)
            return self.fusion(th.cat([branch(observations[key]) for key, branch in self.extractors.items()], dim=1))
        if self._channels_last_pending:
            _lay_out(self.extractors["image"], th.channels_last)
            self._channels_last_pending = False
        device_type = next(iter(observations.values())).device.type
        with th.autocast(device_type, dtype=th.bfloat16):
            inputs = {**observations}
            if "image" in self.extractors:
                inputs["image"] = observations["image"].contiguous(memory_format=th.channels_last)
            parts = [branch(inputs[key]) for key, branch in self.extractors.items()]
            fused = self.fusion(th.cat(parts, dim=1))
        return fused.float()
