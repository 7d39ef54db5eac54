"""Finding a Vulkan device for SAPIEN, and saying exactly what to install when there is none."""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess

from ..errors import AdvaeHubError

MIN_MESA = (23,)  # SAPIEN needs Mesa >= 23 lavapipe; Debian 12's 22.3 lacks descriptorBindingPartiallyBound
LAVAPIPE_ICD = "/usr/share/vulkan/icd.d/lvp_icd.json"
_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


def installed_icds() -> list[str]:
    return sorted(p for d in _ICD_DIRS for p in glob.glob(os.path.join(d, "*.json")))


def gpu_icds() -> list[str]:
    return [p for p in installed_icds() if "nvidia" in os.path.basename(p).lower()]


def configure_vulkan_env() -> None:
    """Point the Vulkan loader at lavapipe unless a GPU driver is there or the user chose an ICD already."""
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return
    if not gpu_icds() and os.path.exists(LAVAPIPE_ICD):
        os.environ["VK_ICD_FILENAMES"] = LAVAPIPE_ICD


def mesa_version() -> str | None:
    if not shutil.which("dpkg-query"):
        return None
    out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "mesa-vulkan-drivers"], capture_output=True, text=True)
    return out.stdout.strip() or None


def debian_upstream_version(version: str) -> tuple[int, ...] | None:
    """The numeric upstream part of a Debian package version, "1:24.2.8-1~bpo12+1" -> (24, 2, 8); None when it
    does not start with a number."""
    m = re.match(r"(?:\d+:)?(\d+(?:\.\d+)*)", version.strip())
    return tuple(int(x) for x in m.group(1).split(".")) if m else None


def mesa_too_old(version: str) -> bool:
    """True when a mesa-vulkan-drivers version is older than SAPIEN's lavapipe needs (compared as numbers,
    so "9.0" < "23"); False when the version cannot be read."""
    parsed = debian_upstream_version(version)
    return parsed is not None and parsed < MIN_MESA


def no_device_message(original: BaseException | None = None) -> str:
    mesa = mesa_version()
    lines = [
        "SAPIEN found no Vulkan rendering device, so nothing can be rendered.",
        f"  Vulkan ICDs installed: {installed_icds() or 'none'}",
        f"  mesa-vulkan-drivers: {mesa or 'not installed'}"
        + ("  (too old: SAPIEN needs Mesa >= 23 lavapipe)" if mesa and mesa_too_old(mesa) else ""),
        f"  VK_ICD_FILENAMES={os.environ.get('VK_ICD_FILENAMES', '')!r}",
        "To fix it, either:",
        "  - run `bash scripts/setup.sh` from the advae_hub repository (installs everything below), or",
        "  - Debian 12: enable the bookworm-backports suite, then",
        "      apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1",
        "  - Ubuntu >= 23.04 / Debian >= 13: apt-get install mesa-vulkan-drivers libvulkan1",
        "  - a machine with an NVIDIA GPU: install the NVIDIA driver with its Vulkan ICD.",
        f"Then, without a GPU, export VK_ICD_FILENAMES={LAVAPIPE_ICD}. `advae-hub doctor` checks the result.",
    ]
    if original is not None:
        lines.append(f"(SAPIEN said: {original})")
    return "\n".join(lines)


class RenderDeviceError(AdvaeHubError, RuntimeError):
    """Raised by every rendering entry point when no usable Vulkan device exists."""
