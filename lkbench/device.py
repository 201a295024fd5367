"""The torch device a run or a model uses: one rule for ``--device`` and ``semantic.device``."""

from __future__ import annotations

__all__ = ["resolve_device"]


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cpu`` and ``cuda`` stay as they are.

    Raises ValueError, naming what is allowed, for any other name and for ``cuda`` without a GPU;
    callers prefix the option or field it came from.
    """
    import torch

    if device not in ("auto", "cpu", "cuda"):
        raise ValueError(f"{device!r} (allowed: auto, cpu, cuda)")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("'cuda' but torch sees no GPU (allowed here: auto, cpu)")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device
