"""Camera frames as the semantic channel handles them: content keys for the caches, and the mirror."""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["image_key", "mirror_image"]


def image_key(image: np.ndarray) -> bytes:
    """Cache key of a frame's content: a 128-bit BLAKE2b digest of its shape and pixels (~20 us at 96 x 96)."""
    digest = hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16)
    digest.update(repr(image.shape).encode())
    return digest.digest()


def mirror_image(image: np.ndarray) -> np.ndarray:
    """The left-right mirror of an ``(H, W, 3)`` frame; the ego sits on the centre column, so it stays put."""
    return np.ascontiguousarray(image[:, ::-1])
