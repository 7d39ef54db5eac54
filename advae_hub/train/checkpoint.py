"""Training checkpoints without pickle: tensors in safetensors, everything else in JSON, written atomically.

A checkpoint directory holds model.safetensors, optim.safetensors + state.json (optimizer scalars,
scheduler, step counters, loss history, Python/NumPy RNG) and rng.safetensors (torch RNG).
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from ..utils.io import atomic_dir_write


def _split_optimizer(opt: torch.optim.Optimizer, prefix: str, tensors: dict) -> dict:
    sd = opt.state_dict()
    state = {}
    for pid, s in sd["state"].items():
        entry = {}
        for k, v in s.items():
            if torch.is_tensor(v):
                tensors[f"{prefix}.{pid}.{k}"] = v.detach().cpu().contiguous()
                entry[k] = {"tensor": f"{prefix}.{pid}.{k}"}
            else:
                entry[k] = v
        state[str(pid)] = entry
    return {"state": state, "param_groups": sd["param_groups"]}


def _join_optimizer(opt: torch.optim.Optimizer, meta: dict, tensors: dict) -> None:
    state = {}
    for pid, s in meta["state"].items():
        state[int(pid)] = {k: tensors[v["tensor"]] if isinstance(v, dict) and "tensor" in v else v for k, v in s.items()}
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def save_checkpoint(path: Path, model, optimizers: dict, schedulers: dict, trainer_state: dict) -> Path:
    def write(tmp: Path):
        save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp / "model.safetensors"))
        tensors: dict = {}
        meta = {
            "optimizers": {n: _split_optimizer(o, n, tensors) for n, o in optimizers.items()},
            "schedulers": {n: s.state_dict() for n, s in schedulers.items()},
            "trainer": trainer_state,
            "python_rng": _py_state(),
            "numpy_rng": _np_state(),
        }
        if tensors:
            save_file(tensors, str(tmp / "optim.safetensors"))
        save_file({"torch": torch.get_rng_state()}, str(tmp / "rng.safetensors"))
        (tmp / "state.json").write_text(json.dumps(meta))

    return atomic_dir_write(path, write)


def load_checkpoint(path: Path, model, optimizers: dict, schedulers: dict) -> dict:
    path = Path(path)
    model.load_state_dict(load_file(str(path / "model.safetensors")))
    meta = json.loads((path / "state.json").read_text())
    tensors = load_file(str(path / "optim.safetensors")) if (path / "optim.safetensors").exists() else {}
    for n, o in optimizers.items():
        _join_optimizer(o, meta["optimizers"][n], tensors)
    for n, s in schedulers.items():
        s.load_state_dict(meta["schedulers"][n])
    torch.set_rng_state(load_file(str(path / "rng.safetensors"))["torch"])
    st = meta["python_rng"]
    random.setstate((st[0], tuple(st[1]), st[2]))
    ns = meta["numpy_rng"]
    np.random.set_state((ns[0], np.asarray(ns[1], dtype=np.uint32), ns[2], ns[3], ns[4]))
    return meta["trainer"]


def _py_state():
    a, b, c = random.getstate()
    return [a, list(b), c]


def _np_state():
    s = np.random.get_state()
    return [s[0], s[1].tolist(), int(s[2]), int(s[3]), float(s[4])]
