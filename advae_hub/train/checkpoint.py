"""One training checkpoint on disk, without pickle: tensors in safetensors, everything else in JSON.

A checkpoint is a directory, written by ``save_checkpoint`` into a temp directory, fsynced and renamed into
place (``advae_hub.utils.io.atomic_dir_write``), so a directory under its final name is always complete:

    state.json                          format tag, counters (step, epoch, ...), the run's settings, the
                                        Python and NumPy RNG states, and the names of everything below
    modules/NAME.safetensors            weights and buffers of each module (safetensors ``save_model``)
    optimizers/NAME/                    LeRobot's format: optimizer_state.safetensors + optimizer_param_groups.json
    schedulers/NAME/                    LeRobot's format: scheduler_state.json
    stateful/NAME.safetensors + .json   any other object with ``state_dict`` / ``load_state_dict`` (a sampler)
    rng.safetensors                     torch's CPU generator and the CUDA generator of the training device

Optimizers and schedulers go through LeRobot's ``save_optimizer_state`` / ``load_optimizer_state`` and
``save_scheduler_state`` / ``load_scheduler_state`` (safetensors + JSON; loading checks the parameter groups'
structure against the optimizer being restored). The RNG states are our own: LeRobot's ``save_rng_state``
drops ``random``'s cached Gaussian, rounds NumPy's to float32 and saves only the current CUDA device, so a
resume could differ from the uninterrupted run.
"""

from __future__ import annotations

import json
import logging
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, load_model, save_file, save_model

from ..errors import AdvaeHubError
from ..utils.io import atomic_dir_write

log = logging.getLogger(__name__)

FORMAT = "advae_hub.train.checkpoint/2"
STATE = "state.json"


class CheckpointError(AdvaeHubError, RuntimeError):
    """A checkpoint is missing, incomplete, of another format or does not fit what is being restored."""


@dataclass
class TrainObjects:
    """Everything a checkpoint saves and restores, by name.

    Attributes:
        modules: ``torch.nn.Module`` s (weights and buffers).
        optimizers / schedulers: their state (Adam-like optimizers: every per-parameter state is a tensor).
        stateful: other objects with ``state_dict()`` / ``load_state_dict()`` whose state is tensors, JSON
            values and (nested) dicts / lists of them, e.g. ``ShuffledBatches``.
        device: the training device; on a GPU its CUDA generator is saved and restored with the CPU one.
    """

    modules: dict[str, torch.nn.Module]
    optimizers: dict[str, torch.optim.Optimizer] = field(default_factory=dict)
    schedulers: dict[str, Any] = field(default_factory=dict)
    stateful: dict[str, Any] = field(default_factory=dict)
    device: torch.device | str | None = None


def _cuda_device(device) -> torch.device | None:
    if device is None:
        return None
    device = torch.device(device)
    if device.type != "cuda":
        return None
    return torch.device("cuda", torch.cuda.current_device() if device.index is None else device.index)


def rng_state(device=None) -> tuple[dict[str, torch.Tensor], dict]:
    """The global random states: (tensors for safetensors, JSON for the rest)."""
    tensors = {"torch": torch.get_rng_state()}
    cuda = _cuda_device(device)
    if cuda is not None:
        tensors["cuda"] = torch.cuda.get_rng_state(cuda)
    a, b, c = random.getstate()
    s = np.random.get_state()
    meta = {
        "python": [a, list(b), c],
        "numpy": [s[0], s[1].tolist(), int(s[2]), int(s[3]), float(s[4])],
        "cuda_device": None if cuda is None else str(cuda),
    }
    return tensors, meta


def set_rng_state(tensors: dict[str, torch.Tensor], meta: dict, device=None) -> None:
    """Restore what ``rng_state`` returned; the CUDA state goes to ``device``'s generator."""
    torch.set_rng_state(tensors["torch"])
    cuda = _cuda_device(device)
    if "cuda" in tensors and cuda is not None:
        torch.cuda.set_rng_state(tensors["cuda"], cuda)
    elif "cuda" in tensors:
        log.warning(
            "checkpoint written on %s, resumed on %s: its CUDA random stream is not restored, so the "
            "run will not match an uninterrupted one",
            meta.get("cuda_device"),
            device or "cpu",
        )
    elif cuda is not None:
        log.warning("checkpoint written on the CPU, resumed on %s: the CUDA random stream starts afresh", cuda)
    a, b, c = meta["python"]
    random.setstate((a, tuple(b), c))
    name, keys, pos, has_gauss, gauss = meta["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, gauss))


def _split(value, prefix: str, tensors: dict):
    """JSON for ``value`` with each tensor replaced by a reference into ``tensors``."""
    if torch.is_tensor(value):
        tensors[prefix] = value.detach().cpu().contiguous()
        return {"__tensor__": prefix}
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"state keys must be strings at {prefix!r}")
        return {k: _split(v, f"{prefix}.{k}", tensors) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_split(v, f"{prefix}.{i}", tensors) for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot checkpoint a {type(value).__name__} at {prefix!r}: use tensors and JSON values")


def _join(value, tensors: dict):
    if isinstance(value, dict):
        if set(value) == {"__tensor__"}:
            return tensors[value["__tensor__"]]
        return {k: _join(v, tensors) for k, v in value.items()}
    if isinstance(value, list):
        return [_join(v, tensors) for v in value]
    return value


def _optimizer_state(opt: torch.optim.Optimizer) -> dict:
    """``opt.state_dict()`` with contiguous CPU tensors (channels-last moments cannot go into safetensors)."""
    sd = opt.state_dict()
    state = {}
    for pid, s in sd["state"].items():
        for k, v in s.items():
            if not torch.is_tensor(v):
                raise TypeError(f"optimizer state {k!r} of parameter {pid} is a {type(v).__name__}, not a tensor")
        state[pid] = {k: v.detach().cpu().contiguous() for k, v in s.items()}
    return {"state": state, "param_groups": sd["param_groups"]}


def save_checkpoint(path: str | Path, objects: TrainObjects, counters: dict, settings: dict | None = None) -> Path:
    """Write a complete checkpoint at ``path`` atomically (see the module docstring); returns ``path``."""
    from lerobot.optim.optimizers import save_optimizer_state
    from lerobot.optim.schedulers import save_scheduler_state

    def write(tmp: Path) -> None:
        (tmp / "modules").mkdir()
        for name, module in objects.modules.items():
            save_model(module, str(tmp / "modules" / f"{name}.safetensors"), force_contiguous=True)
        for name, opt in objects.optimizers.items():
            d = tmp / "optimizers" / name
            d.mkdir(parents=True)
            save_optimizer_state(opt, d, optim_state_dict=_optimizer_state(opt))
        for name, sched in objects.schedulers.items():
            d = tmp / "schedulers" / name
            d.mkdir(parents=True)
            save_scheduler_state(sched, d)
        stateful = {}
        if objects.stateful:
            (tmp / "stateful").mkdir()
        for name, obj in objects.stateful.items():
            tensors: dict = {}
            stateful[name] = _split(obj.state_dict(), name, tensors)
            save_file(tensors, str(tmp / "stateful" / f"{name}.safetensors"))
        rng_tensors, rng_meta = rng_state(objects.device)
        save_file(rng_tensors, str(tmp / "rng.safetensors"))
        meta = {
            "format": FORMAT,
            "counters": counters,
            "settings": settings,
            "rng": rng_meta,
            "stateful": stateful,
            "modules": sorted(objects.modules),
            "optimizers": sorted(objects.optimizers),
            "schedulers": sorted(objects.schedulers),
        }
        (tmp / STATE).write_text(json.dumps(meta))  # written last: fsynced and renamed with the rest

    return atomic_dir_write(path, write)


def read_checkpoint_meta(path: str | Path) -> dict:
    """``state.json`` of a checkpoint, checked for its format."""
    path = Path(path)
    try:
        meta = json.loads((path / STATE).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path} is not a complete checkpoint: it has no {STATE}") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path / STATE} is not valid JSON ({e})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is a checkpoint of format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def load_checkpoint(path: str | Path, objects: TrainObjects) -> dict:
    """Restore ``objects`` and the global RNG states from the checkpoint at ``path``; returns its state.json
    (``counters``, ``settings``, ...)."""
    from lerobot.optim.optimizers import load_optimizer_state
    from lerobot.optim.schedulers import load_scheduler_state

    path = Path(path)
    meta = read_checkpoint_meta(path)
    for kind in ("modules", "optimizers", "schedulers"):
        have, want = meta[kind], sorted(getattr(objects, kind))
        if have != want:
            raise CheckpointError(f"{path} holds {kind} {have}, but {want} are being restored")
    if sorted(meta["stateful"]) != sorted(objects.stateful):
        raise CheckpointError(
            f"{path} holds state of {sorted(meta['stateful'])}, but {sorted(objects.stateful)} are being restored"
        )
    for name, module in objects.modules.items():
        try:
            load_model(module, str(path / "modules" / f"{name}.safetensors"), strict=True)
        except RuntimeError as e:
            raise CheckpointError(f"{path}: module {name!r} does not fit the checkpoint: {e}") from None
    for name, opt in objects.optimizers.items():
        try:
            load_optimizer_state(opt, path / "optimizers" / name)
        except (ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: optimizer {name!r} does not fit the checkpoint: {e}") from None
    for name, sched in objects.schedulers.items():
        try:
            load_scheduler_state(sched, path / "schedulers" / name)
        except (ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: scheduler {name!r} does not fit the checkpoint: {e}") from None
    for name, obj in objects.stateful.items():
        obj.load_state_dict(_join(meta["stateful"][name], load_file(str(path / "stateful" / f"{name}.safetensors"))))
    set_rng_state(load_file(str(path / "rng.safetensors")), meta["rng"], objects.device)
    return meta


LEGACY_FORMAT_FILES = ("model.safetensors", "state.json", "rng.safetensors")


def load_legacy_checkpoint(path: str | Path, model, optimizers: dict, schedulers: dict) -> dict:
    """Restore a checkpoint of the earlier single-directory layout (advae_hub <= 0.1: ``OUTPUT/checkpoint`` with
    model.safetensors, optim.safetensors, rng.safetensors and a state.json holding the optimizer scalars, the
    schedulers, the Python/NumPy RNG and the trainer state with its whole loss history); returns that trainer
    state. The trainer migrates such a checkpoint to the current layout once, then resumes it exactly."""
    path = Path(path)
    missing = [f for f in LEGACY_FORMAT_FILES if not (path / f).exists()]
    if missing:
        raise CheckpointError(f"{path} is not a complete checkpoint of the earlier layout: it lacks {missing}")
    meta = json.loads((path / "state.json").read_text())
    model.load_state_dict(load_file(str(path / "model.safetensors")))
    tensors = load_file(str(path / "optim.safetensors")) if (path / "optim.safetensors").exists() else {}
    for name, opt in optimizers.items():
        saved = meta["optimizers"][name]
        state = {
            int(pid): {k: tensors[v["tensor"]] if isinstance(v, dict) and "tensor" in v else v for k, v in s.items()}
            for pid, s in saved["state"].items()
        }
        opt.load_state_dict({"state": state, "param_groups": saved["param_groups"]})
    for name, sched in schedulers.items():
        sched.load_state_dict(meta["schedulers"][name])
    set_rng_state(
        load_file(str(path / "rng.safetensors")),
        {"python": meta["python_rng"], "numpy": meta["numpy_rng"], "cuda_device": None},
    )
    return meta["trainer"]
