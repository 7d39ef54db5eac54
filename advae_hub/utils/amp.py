"""Mixed precision: which autocast dtype to use on a device, why, and the autocast context for it.

``precision="auto"`` picks bf16 only where the device computes it natively (CPUs with AMX or AVX512-BF16, GPUs
with bf16 support) and fp32 elsewhere: on AVX-512 CPUs without bf16 instructions oneDNN emulates bf16, and the
quick ADVAE trained 1.7x slower in emulated bf16 than in fp32. ``bf16`` asks for bf16 wherever a kernel exists
(emulated or not); ``fp32`` turns autocast off.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import torch

from ..errors import ConfigError
from .hardware import CpuKind, cpu_kind

log = logging.getLogger(__name__)


PRECISIONS = ("auto", "fp32", "bf16")


@dataclass(frozen=True)
class PrecisionChoice:
    """Attributes:
    requested: the precision asked for (``auto``, ``fp32``, ``bf16``).
    used: what runs: ``bf16`` (autocast) or ``fp32``.
    reason: why, in a few words (the device and what it computes natively).
    device: the device type the choice is for.
    """

    requested: str
    used: str
    reason: str
    device: str

    @property
    def dtype(self) -> torch.dtype | None:
        """The autocast dtype, or None for plain fp32."""
        return torch.bfloat16 if self.used == "bf16" else None

    def to_dict(self) -> dict:
        return {"requested": self.requested, "used": self.used, "reason": self.reason, "device": self.device}


def check_precision(precision: str) -> None:
    """Refuse a precision other than ``auto``, ``fp32`` and ``bf16`` (configs call it when built, not when first used)."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be 'auto', 'fp32' or 'bf16', got {precision!r}")


def choose_precision(
    precision: str, device: torch.device | str = "cpu", kind: CpuKind | None = None
) -> PrecisionChoice:
    """What ``precision`` means on ``device``, with the reason; ``kind``: the CPU to decide for (default: this one)."""
    check_precision(precision)
    device = torch.device(device)
    if precision == "fp32":
        return PrecisionChoice(precision, "fp32", "fp32 requested", device.type)
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        name = torch.cuda.get_device_name(index)
        if torch.cuda.is_bf16_supported():
            return PrecisionChoice(precision, "bf16", f"GPU {name} computes bf16 natively", device.type)
        return PrecisionChoice(precision, "fp32", f"GPU {name} has no native bf16", device.type)
    if device.type != "cpu":
        return PrecisionChoice(precision, "fp32", f"no bf16 autocast chosen for device type {device.type}", device.type)
    kind = kind or cpu_kind()
    if kind.native_bf16:
        return PrecisionChoice(precision, "bf16", f"CPU {kind.label} computes bf16 natively", "cpu")
    if precision == "auto":
        why = "bf16 capped off by ONEDNN_MAX_CPU_ISA" if (kind.amx or kind.avx512_bf16) else "no AMX or AVX512-BF16"
        return PrecisionChoice(precision, "fp32", f"CPU {kind.label}: {why} (bf16 would be emulated or absent)", "cpu")
    if _onednn_has_bf16():
        _warn_emulated(kind.label)
        return PrecisionChoice(
            precision, "bf16", f"bf16 requested; CPU {kind.label} emulates it (slower than fp32)", "cpu"
        )
    _warn_no_bf16(kind.label)
    return PrecisionChoice(precision, "fp32", f"bf16 requested; CPU {kind.label} has no bf16 kernels", "cpu")


def autocast_dtype(precision: str, device: torch.device | str = "cpu") -> torch.dtype | None:
    """The autocast dtype for ``precision`` on ``device``, or None for plain fp32."""
    return choose_precision(precision, device).dtype


@functools.cache
def _onednn_has_bf16() -> bool:
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


@functools.cache
def _warn_emulated(label: str) -> None:
    log.warning(
        "precision=bf16 on CPU %s, which emulates bf16 (slower than fp32 here); precision=auto picks fp32", label
    )


@functools.cache
def _warn_no_bf16(label: str) -> None:
    log.warning("this CPU (%s) has no bf16 kernels; running in fp32 instead", label)


def autocast(device_type: str, dtype: torch.dtype | None):
    """``torch.autocast`` to ``dtype``, or a no-op context when ``dtype`` is None."""
    return torch.autocast(device_type, dtype=dtype or torch.bfloat16, enabled=dtype is not None)


def full_precision(t: torch.Tensor) -> torch.Tensor:
    """``t`` in float32 if autocast left it in a 16-bit type; float32 and float64 stay as they are."""
    return t.float() if t.dtype in (torch.bfloat16, torch.float16) else t
