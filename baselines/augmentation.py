"""Exact left-right mirroring of lane-keeping observations and actions.

Lane keeping is symmetric under a left-right reflection of the world: a car drifting right in a
left bend, reflected, is a car drifting left in a right bend, and the right reaction is the same
steering with the opposite sign. So every collected transition gives a second, equally valid one
(used by :class:`baselines.fuse_ppo.MirrorPPO`). The reflection of each observation key:

============================  ==============================================================
``image`` (..., C, H, W)      flipped along the width axis (the last one): in both camera views
                              the ego's heading is the centre column, so the flip is the
                              reflection about the ego
``lidar`` (..., B)            beams reversed: beam ``i`` at angle ``a`` becomes beam ``B-1-i`` at
                              ``-a`` (beam 0 is the car's left, the layout is symmetric)
``pid`` (..., 1) or (..., 2)  the correction negated (it steers the other way), the speed
                              offset (``pid.speed_target_kmh``) unchanged
``semantic``                  swapped with ``semantic_mirror`` (the tokens or embedding of the
``semantic_mirror``           mirrored frame, computed by the semantic channel), and back
any other key                 unchanged (it must be invariant under the reflection)
============================  ==============================================================

and of the action ``[steering, speed]``: steering negated, speed unchanged.

Every operation is a permutation or a sign flip, so the mirror is exact: mirroring twice gives the
input back bit for bit, and a left-right symmetric observation mirrors to itself (a zero ``pid``
becomes ``-0.0``, equal to ``0.0`` though not bitwise). Text is not reflected token by token, which
is why the semantic channel provides the mirrored frame's tokens itself; an observation with
``semantic`` and no ``semantic_mirror`` cannot be mirrored exactly and is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

import numpy as np
import torch as th

__all__ = ["mirror_observation", "mirror_action", "SEMANTIC_KEY", "SEMANTIC_MIRROR_KEY"]

Array = TypeVar("Array", np.ndarray, th.Tensor)

SEMANTIC_KEY = "semantic"
"""Observation key of the semantic channel (tokens or embedding of the current frame)."""
SEMANTIC_MIRROR_KEY = "semantic_mirror"
"""Observation key of the same channel computed on the left-right mirrored frame."""

_SINGLE_SHAPES: dict[str, tuple[str, ...]] = {"image": ("C", "H", "W"), "lidar": ("B",), "pid": ("P",)}
"""Axes of one observation of the keys the mirror transforms (a batch adds a leading ``N``)."""


def _flip_last_axis(x: Array) -> Array:
    """A contiguous copy of ``x`` reversed along its last axis."""
    if isinstance(x, th.Tensor):
        return th.flip(x, dims=(-1,))
    return np.ascontiguousarray(np.flip(x, axis=-1))


def _negate_first(x: Array) -> Array:
    """A copy of ``x`` with its last axis' first entry negated, the rest as they are (the action's steering,
    the PID feature's correction)."""
    negated = x.clone() if isinstance(x, th.Tensor) else x.copy()
    negated[..., 0] = -x[..., 0]
    return negated


def _check_layout(obs: Mapping[str, np.ndarray | th.Tensor], batch: bool) -> None:
    """Refuse arrays whose number of axes does not match one observation (or one batch of them)."""
    for key, axes in _SINGLE_SHAPES.items():
        expected: tuple[str, ...] = ("N", *axes) if batch else axes
        if key in obs and obs[key].ndim != len(expected):
            raise ValueError(
                f"mirror_observation: {key!r} has shape {tuple(obs[key].shape)}, expected "
                f"({', '.join(expected)}{',' if len(expected) == 1 else ''}) with batch={batch}"
            )
    if SEMANTIC_KEY in obs and SEMANTIC_MIRROR_KEY not in obs:
        raise ValueError(
            f"mirror_observation: the observation has {SEMANTIC_KEY!r} but no {SEMANTIC_MIRROR_KEY!r}: "
            "the tokens of the mirrored frame are unknown (enable the semantic channel's mirrored key, "
            "or drop 'semantic' from the observation)"
        )


def mirror_observation(obs: Mapping[str, Array], batch: bool) -> dict[str, Array]:
    """The left-right mirror image of an observation dict (numpy arrays or torch tensors).

    :param obs: observation entries; ``image`` channel-first ``(C, H, W)``, ``lidar`` ``(B,)``,
        ``pid`` ``(1,)`` or ``(2,)``, each with a leading batch axis ``N`` when ``batch`` is true.
    :param batch: whether the arrays carry a leading batch axis (checked against the shapes above;
        the mirror itself acts on the trailing axes only).
    :return: a new dict with the same keys; transformed entries are new arrays, unchanged ones are
        the input objects.
    :raises ValueError: on a wrong number of axes, or ``semantic`` without ``semantic_mirror``.
    """
    _check_layout(obs, batch)
    mirrored: dict[str, Array] = dict(obs)
    if "image" in obs:
        mirrored["image"] = _flip_last_axis(obs["image"])
    if "lidar" in obs:
        mirrored["lidar"] = _flip_last_axis(obs["lidar"])
    if "pid" in obs:
        mirrored["pid"] = _negate_first(obs["pid"])
    if SEMANTIC_KEY in obs:
        mirrored[SEMANTIC_KEY], mirrored[SEMANTIC_MIRROR_KEY] = obs[SEMANTIC_MIRROR_KEY], obs[SEMANTIC_KEY]
    return mirrored


def mirror_action(actions: Array) -> Array:
    """The mirrored action(s): steering ``a[..., 0]`` negated, speed ``a[..., 1]`` unchanged.

    :param actions: ``(..., 2)`` normalised actions, numpy or torch.
    :return: a new array of the same shape and dtype.
    """
    if actions.ndim == 0 or actions.shape[-1] != 2:
        raise ValueError(
            f"mirror_action: expected actions of shape (..., 2) [steering, speed], got {tuple(actions.shape)}"
        )
    return _negate_first(actions)
