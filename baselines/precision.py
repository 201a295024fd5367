"""The numeric path of the learners' networks: fp32, or bf16 mixed precision where the hardware has it.

``bf16`` runs the fused extractor (the CNN and the fusion layer, nearly all of the arithmetic) under
torch autocast in bfloat16 with channels-last images, forward and backward; its output, the policy
and value heads, the distributions (log-probabilities, ratios), advantages, value targets, losses and
the optimiser state stay fp32, and so do the weights (autocast casts copies). So a model saved in
one precision loads and runs in the other: only :func:`set_precision` changes.

``auto`` is bf16 where the device computes it natively (a CPU with AVX512-BF16 or AMX, a CUDA GPU
with bf16 support) and fp32 elsewhere. ``fp32`` repeats bit for bit on one machine; where the kernels
use another instruction set (:func:`kernel_isa`: AVX2 against AVX-512, say) its sums run in another
order and the last bits differ from the first update on (``lkbench bench determinism``). bf16's
kernels differ between CPU generations even where the instruction set's name is the same.
"""

from __future__ import annotations

import logging
import platform
from pathlib import Path
from typing import TYPE_CHECKING, Literal, get_args

if TYPE_CHECKING:
    from torch import nn

__all__ = ["PRECISIONS", "Precision", "cpu_model", "kernel_isa", "native_bf16", "resolve_precision", "set_precision"]

log = logging.getLogger(__name__)

Precision = Literal["auto", "fp32", "bf16"]
"""What a learner's ``precision`` setting accepts."""
PRECISIONS: tuple[str, ...] = get_args(Precision)
_CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def _cpuinfo(field: str) -> list[str]:
    """The values of ``field`` in Linux's ``/proc/cpuinfo``, one per core; none elsewhere."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    return [line.split(":", 1)[1].strip() for line in text.splitlines() if line.split(":", 1)[0].strip() == field]


def _cpu_flags() -> set[str]:
    return {flag for flags in _cpuinfo("flags") for flag in flags.split()}


def cpu_model() -> str:
    """The CPU's model name (``AMD EPYC``, ``Intel(R) Xeon(R) Platinum ...``), or its architecture
    where the system does not say."""
    return next(iter(_cpuinfo("model name")), "") or platform.processor() or platform.machine()


def kernel_isa() -> str:
    """The instruction set torch's CPU kernels dispatch to here: ``AVX512``, ``AVX2`` or ``DEFAULT``.
    fp32 results cannot repeat bit for bit between CPUs where it differs."""
    import torch

    return str(torch.backends.cpu.get_cpu_capability())


def native_bf16(device: str) -> bool:
    """Whether ``device`` (``cpu`` or ``cuda``) computes bfloat16 matrix products natively."""
    import torch  # here, not at import: planning a run resolves precision before torch is needed

    if device == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if hasattr(torch.cpu, "_is_avx512_bf16_supported") and torch.cpu._is_avx512_bf16_supported():
        return True
    return bool(set(_CPU_BF16_FLAGS) & _cpu_flags())


def resolve_precision(precision: str, device: str) -> Literal["fp32", "bf16"]:
    """``auto`` -> ``bf16`` where :func:`native_bf16`, else ``fp32``; ``fp32`` and ``bf16`` stay.

    ``bf16`` on a device without native support is allowed (torch emulates it, slowly) and logged.
    Raises ValueError naming what is allowed for any other name.
    """
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision == "fp32":
        return "fp32"
    if precision == "bf16":
        if not native_bf16(device):
            log.warning("precision bf16 on %s without native bf16: torch emulates it, slower than fp32", device)
        return "bf16"
    raise ValueError(f"precision {precision!r} (allowed: {', '.join(PRECISIONS)})")


def set_precision(module: nn.Module, precision: Literal["fp32", "bf16"], missing_ok: bool = False) -> None:
    """Switch every fused extractor inside ``module`` (a policy, or a model's ``policy``) to ``precision``.

    :param missing_ok: leave a module without one as it is (a plugin's own network: its precision is the
        plugin's); else that is a ValueError.
    """
    from baselines.extractor import FusedExtractor

    found = [m for m in module.modules() if isinstance(m, FusedExtractor)]
    if not found and missing_ok:
        return
    if not found:
        raise ValueError(f"set_precision: {type(module).__name__} holds no FusedExtractor")
    for extractor in found:
        extractor.set_precision(precision)
