"""precision="auto": bf16 only where the CPU computes it natively, the reason recorded, the kind named."""

import pytest
import torch

from advae_hub.errors import ConfigError
from advae_hub.utils.amp import autocast_dtype, check_precision, choose_precision
from advae_hub.utils.hardware import cpu_kind, kind_from_cpuinfo

# The first lines of /proc/cpuinfo on the three kinds this project lands on (flags cut to what matters).
BASE = "fpu sse sse2 ssse3 sse4_1 sse4_2 avx fma avx2"
AMX = f"vendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Platinum 8481C\nflags\t\t: {BASE} avx512f avx512bw avx512_bf16 amx_bf16 amx_tile\n"
AVX512 = f"vendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) CPU @ 2.00GHz\nflags\t\t: {BASE} avx512f avx512bw avx512vl\n"
AMD = f"vendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\nflags\t\t: {BASE}\n"


@pytest.mark.parametrize(
    "text, label, native", [(AMX, "intel-amx", True), (AVX512, "intel-avx512", False), (AMD, "amd-avx2", False)]
)
def test_cpu_kinds_read_from_cpuinfo(text, label, native):
    kind = kind_from_cpuinfo(text)
    assert (kind.label, kind.native_bf16) == (label, native)
    assert kind.to_dict()["label"] == label


def test_auto_picks_bf16_only_where_it_is_native():
    assert choose_precision("auto", "cpu", kind=kind_from_cpuinfo(AMX)).used == "bf16"
    # AVX-512 without bf16 instructions: oneDNN would emulate bf16, slower than fp32
    choice = choose_precision("auto", "cpu", kind=kind_from_cpuinfo(AVX512))
    assert choice.used == "fp32" and choice.dtype is None and "intel-avx512" in choice.reason
    assert choose_precision("auto", "cpu", kind=kind_from_cpuinfo(AMD)).used == "fp32"


def test_an_isa_cap_below_bf16_turns_native_bf16_off():
    capped = kind_from_cpuinfo(AMX, isa_cap="AVX512_CORE")
    assert not capped.native_bf16 and "ONEDNN_MAX_CPU_ISA=AVX512_CORE" in capped.label
    assert "capped" in choose_precision("auto", "cpu", kind=capped).reason
    assert kind_from_cpuinfo(AMX, isa_cap="AVX512_CORE_AMX").native_bf16


def test_explicit_precisions_are_kept():
    amx = kind_from_cpuinfo(AMX)
    assert choose_precision("fp32", "cpu", kind=amx).used == "fp32"
    assert choose_precision("bf16", "cpu", kind=amx).dtype is torch.bfloat16
    # bf16 asked for on a kind without native bf16: emulated where oneDNN has kernels, else fp32; said either way
    emulated = choose_precision("bf16", "cpu", kind=kind_from_cpuinfo(AVX512))
    assert "bf16 requested" in emulated.reason
    assert emulated.used == ("bf16" if torch.ops.mkldnn._is_mkldnn_bf16_supported() else "fp32")


def test_this_machine_decides_as_its_kind_says():
    want = torch.bfloat16 if cpu_kind().native_bf16 else None
    assert autocast_dtype("auto", torch.device("cpu")) is want


def test_unknown_precisions_are_refused():
    with pytest.raises(ConfigError, match="'auto', 'fp32' or 'bf16'"):
        check_precision("fp16")


def test_doctor_names_the_cpu_kind_and_what_auto_picks():
    from advae_hub.doctor import report

    text, _ = report()
    assert f"[{cpu_kind().label}]" in text
    choice = choose_precision("auto")
    assert f"precision=auto on cpu: {choice.used} ({choice.reason})" in text
