"""`advae-hub doctor`: versions, the render device SAPIEN picks, and what to install when it cannot render."""

from __future__ import annotations

import importlib.metadata as md
import platform


def report() -> tuple[str, bool]:
    lines = [f"python {platform.python_version()} ({platform.machine()})"]
    for dist in (
        "advae-hub",
        "torch",
        "torchvision",
        "lerobot",
        "accelerate",
        "datasets",
        "huggingface-hub",
        "sapien",
        "safetensors",
        "diffusers",
        "lerobot_policy_advae_act",
        "lerobot_policy_advae_diffusion",
        "lerobot_env_advae_tabletop",
    ):  # the last three: LeRobot plugins (plugins/)
        try:
            lines.append(f"{dist} {md.version(dist)}")
        except md.PackageNotFoundError:
            lines.append(f"{dist} NOT INSTALLED (run `bash scripts/setup.sh`)")
    import torch

    lines.append(
        f"torch device: {'cuda (' + torch.cuda.get_device_name(0) + ')' if torch.cuda.is_available() else 'cpu'}"
    )
    from .utils.amp import choose_precision
    from .utils.hardware import cpu_kind

    kind = cpu_kind()
    lines.append(f"cpu: {kind.model} [{kind.label}], {torch.get_num_threads()} torch threads")
    for device in ["cpu"] + (["cuda"] if torch.cuda.is_available() else []):
        choice = choose_precision("auto", device)
        lines.append(f"precision=auto on {device}: {choice.used} ({choice.reason})")
    from .sim.device import RenderDeviceError, gpu_icds

    try:
        from .sim.renderer import render_device_name

        name = render_device_name()
        kind = "CPU lavapipe" if "llvmpipe" in name.lower() else "GPU"
        lines.append(f"render device: {name} [{kind}]" + (f" GPU ICDs: {gpu_icds()}" if gpu_icds() else ""))
        ok = True
    except RenderDeviceError as e:
        lines.append(f"render device: NONE\n{e}")
        ok = False
    return "\n".join(lines), ok
