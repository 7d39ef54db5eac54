"""What kind of machine this is, as far as speed and floating-point results depend on it.

Machines of one nominal kind differ: an Intel Xeon with AMX, one with AVX-512 but no bf16 instructions, an AMD
EPYC with AVX2. oneDNN reports bf16 support on any AVX-512 CPU (it emulates bf16 there, slower than fp32), so
the native instructions are read from the CPU itself, and ``ONEDNN_MAX_CPU_ISA`` (oneDNN's documented cap on
the instruction set its kernels use) is honoured.
"""

from __future__ import annotations

import functools
import os
import platform
from dataclasses import asdict, dataclass

# oneDNN ISA names (ONEDNN_MAX_CPU_ISA) whose kernels compute bf16 natively.
_NATIVE_BF16_ISAS = (
    "AVX512_CORE_BF16",
    "AVX10_1_512",
    "AVX512_CORE_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512_AMX",
    "AVX10_1_512_AMX_FP16",
    "AVX10_2_512",
    "AVX10_2_512_AMX_2",
    "ALL",
    "DEFAULT",
)


@dataclass(frozen=True)
class CpuKind:
    """Attributes:
    model: the CPU's model name (``/proc/cpuinfo``, else ``platform.processor()``).
    vendor: ``intel``, ``amd``, ``arm`` or ``unknown``.
    amx: AMX bf16 tiles (``amx_bf16``).
    avx512_bf16: AVX-512 bf16 instructions.
    avx512: AVX-512 foundation.
    avx2: AVX2.
    isa_cap: ``ONEDNN_MAX_CPU_ISA`` when set (it limits the kernels oneDNN uses), else None.
    """

    model: str
    vendor: str
    amx: bool
    avx512_bf16: bool
    avx512: bool
    avx2: bool = False
    isa_cap: str | None = None

    @property
    def native_bf16(self) -> bool:
        """Whether oneDNN's kernels compute bf16 in hardware here (AMX or AVX512-BF16, and no ISA cap below it)."""
        has = self.amx or self.avx512_bf16
        if self.isa_cap is not None and self.isa_cap.upper() not in _NATIVE_BF16_ISAS:
            return False
        return has

    @property
    def label(self) -> str:
        """A short name of the kind: ``intel-amx``, ``intel-avx512-bf16``, ``intel-avx512`` (no bf16), ``amd-avx2``..."""
        if self.amx:
            isa = "amx"
        elif self.avx512_bf16:
            isa = "avx512-bf16"
        elif self.avx512:
            isa = "avx512"
        else:
            isa = "avx2" if self.avx2 else "base"
        cap = f" (ONEDNN_MAX_CPU_ISA={self.isa_cap})" if self.isa_cap else ""
        return f"{self.vendor}-{isa}{cap}"

    def to_dict(self) -> dict:
        return {**asdict(self), "label": self.label, "native_bf16": self.native_bf16}


def parse_cpuinfo(text: str) -> tuple[str, set[str], str]:
    """(model name, flags, vendor id) of the first processor in a ``/proc/cpuinfo`` text."""
    model, flags, vendor = "", set(), ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key in ("flags", "Features") and not flags:
            flags = set(value.split())
        elif key == "vendor_id" and not vendor:
            vendor = value.strip()
    return model, flags, vendor


@functools.cache
def cpu_kind() -> CpuKind:
    """This machine's CPU kind (cached per process)."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:  # macOS, Windows
        text = ""
    return kind_from_cpuinfo(text, os.environ.get("ONEDNN_MAX_CPU_ISA") or None)


def kind_from_cpuinfo(text: str, isa_cap: str | None = None) -> CpuKind:
    """The CPU kind a ``/proc/cpuinfo`` text describes (empty text: torch's own probe of this CPU)."""
    model, flags, vendor_id = parse_cpuinfo(text)
    model = model or platform.processor() or platform.machine()
    who = f"{vendor_id} {model}".lower()
    if "intel" in who:
        vendor = "intel"
    elif "amd" in who:
        vendor = "amd"
    elif platform.machine().lower() in ("arm64", "aarch64"):
        vendor = "arm"
    else:
        vendor = "unknown"
    amx, bf16, avx512, avx2 = "amx_bf16" in flags, "avx512_bf16" in flags, "avx512f" in flags, "avx2" in flags
    if not flags:  # no /proc/cpuinfo: ask torch's own CPU probe (cpuinfo library)
        amx, bf16, avx512, avx2 = _torch_cpu_probe()
    return CpuKind(model=model, vendor=vendor, amx=amx, avx512_bf16=bf16, avx512=avx512, avx2=avx2, isa_cap=isa_cap)


def _torch_cpu_probe() -> tuple[bool, bool, bool, bool]:
    import torch

    cpu = torch._C._cpu
    probe = lambda name: bool(getattr(cpu, name, lambda: False)())  # noqa: E731 - absent in older torch: False
    return (
        probe("_is_amx_tile_supported"),
        probe("_is_avx512_bf16_supported"),
        probe("_is_avx512_supported"),
        probe("_is_avx2_supported"),
    )
