"""Mixed precision: which autocast dtype a device supports, and the autocast context for it."""

from __future__ import annotations

import functools
import logging

import torch

from ..errors import ConfigError

log = logging.getLogger(__name__)


PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str) -> None:
    """Refuse a precision other than ``fp32`` and ``bf16`` (configs call it when built, not when first used)."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be 'fp32' or 'bf16', got {precision!r}")


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for ``precision`` on ``device``, or None for plain fp32."""
    check_precision(precision)
    if precision == "fp32":
        return None
    if device.type == "cpu" and not _cpu_has_bf16():
        return None
    return torch.bfloat16


@functools.cache
def _cpu_has_bf16() -> bool:
    """Whether oneDNN has bf16 kernels on this CPU; says so once per process when not."""
    ok = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    if not ok:
        log.warning("this CPU has no bf16 kernels (AVX512-BF16/AMX); running in fp32 instead")
    return ok


def autocast(device_type: str, dtype: torch.dtype | None):
    """``torch.autocast`` to ``dtype``, or a no-op context when ``dtype`` is None."""
    return torch.autocast(device_type, dtype=dtype or torch.bfloat16, enabled=dtype is not None)


def full_precision(t: torch.Tensor) -> torch.Tensor:
    """``t`` in float32 if autocast left it in a 16-bit type; float32 and float64 stay as they are."""
    return t.float() if t.dtype in (torch.bfloat16, torch.float16) else t
