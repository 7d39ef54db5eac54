"""huggingface_hub-style persistence: ``save_pretrained`` / ``from_pretrained`` / ``push_to_hub`` with
``config.json`` + ``model.safetensors`` + a generated model card. Weights are never unpickled."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from ..errors import AdvaeHubError

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"
_PICKLED = ("pytorch_model.bin", "model.pt", "model.pth", "model.ckpt", "pytorch_model.pt")


class PretrainedLoadError(AdvaeHubError, RuntimeError):
    """A checkpoint directory is incomplete or does not fit the architecture."""


class HubUnavailableError(AdvaeHubError, RuntimeError):
    """The Hub cannot be used from here: offline mode, no network or no token."""


def _atomic_dir_write(target: Path, write) -> Path:
    """Write into a sibling temp dir and rename it into place: a reader never sees half a checkpoint."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        write(tmp)
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.rename(target, old)
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def resolve_pretrained(name_or_path: str | Path, revision: str | None = None, cache_dir: str | None = None) -> Path:
    """A local directory as is; a zoo name from the local zoo cache (or its Hub repo); else a Hub repo id
    resolved by huggingface_hub (cached; works with HF_HUB_OFFLINE=1 once cached)."""
    p = Path(name_or_path)
    if p.is_dir():
        return p
    from .zoo import get_zoo_entry, installed_path, is_zoo_name

    repo_id, rev = str(name_or_path), revision
    if is_zoo_name(str(name_or_path)):
        local = installed_path(str(name_or_path))
        if (local / WEIGHTS_NAME).is_file():
            return local
        entry = get_zoo_entry(str(name_or_path))
        repo_id, rev = entry.hub_repo_id, revision or entry.hub_revision
    if p.exists() or str(name_or_path).startswith((".", "/")) or str(name_or_path).count("/") > 1:
        raise PretrainedLoadError(f"{name_or_path} is not a directory with {CONFIG_NAME} and {WEIGHTS_NAME}")
    from huggingface_hub import snapshot_download

    try:
        return Path(
            snapshot_download(
                repo_id, revision=rev, cache_dir=cache_dir, allow_patterns=[CONFIG_NAME, WEIGHTS_NAME, CARD_NAME]
            )
        )
    except Exception as e:
        hint = (
            f"; build it locally with `advae-hub zoo build {name_or_path}`" if is_zoo_name(str(name_or_path)) else ""
        )
        raise PretrainedLoadError(
            f"could not resolve {name_or_path!r} (revision {rev}) locally or on the Hub: {type(e).__name__}: {e}{hint}"
        ) from e


def read_config_dict(directory: Path) -> dict:
    directory = Path(directory)
    pickled = [n for n in _PICKLED if (directory / n).exists()]
    if not (directory / WEIGHTS_NAME).is_file():
        if pickled:
            raise PretrainedLoadError(
                f"{directory} has {pickled} but no {WEIGHTS_NAME}: pickled weights are never loaded (they can run "
                "code). Convert them in a trusted environment with safetensors.torch.save_file(state_dict, ...)"
            )
        raise PretrainedLoadError(f"{directory} is missing {WEIGHTS_NAME}")
    if not (directory / CONFIG_NAME).is_file():
        raise PretrainedLoadError(f"{directory} is missing {CONFIG_NAME}")
    try:
        return json.loads((directory / CONFIG_NAME).read_text())
    except json.JSONDecodeError as e:
        raise PretrainedLoadError(f"{directory / CONFIG_NAME} is not valid JSON: {e}") from e


def load_weights(model: torch.nn.Module, path: Path) -> None:
    """Load safetensors weights, naming every missing, unexpected or mis-shaped tensor."""
    want = model.state_dict()
    try:
        with safe_open(str(path), framework="pt") as f:
            got = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:
        raise PretrainedLoadError(f"{path} is not a readable safetensors file: {e}") from e
    # Training-state buffers added after weights were first published (the adversary's blind bound, the
    # pseudo-label frequencies) start empty when an older file lacks them, as they would in a new run.
    optional = ("blind.mean_image", "blind.count", "pseudo_labels.frequencies")
    missing = sorted(k for k in set(want) - set(got) if k not in optional)
    unexpected = sorted(set(got) - set(want))
    shapes = [f"{k}: file {tuple(got[k].shape)} vs model {tuple(want[k].shape)}" for k in want if k in got and got[k].shape != want[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing tensors {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected tensors {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append("wrong shapes " + "; ".join(shapes[:5]))
        raise PretrainedLoadError(f"{path} does not fit the architecture in config.json: " + ", ".join(parts))
    model.load_state_dict(got, strict=not (set(want) - set(got)))


class HubMixin:
    """Adds save_pretrained / from_pretrained / push_to_hub to a module with a dataclass ``config``."""

    def save_pretrained(self, save_directory: str | Path, model_card: str | None = None) -> Path:
        from .card import model_card as make_card

        def write(tmp: Path):
            (tmp / CONFIG_NAME).write_text(json.dumps(self.config.to_dict(), indent=2))
            state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
            save_file(state, str(tmp / WEIGHTS_NAME), metadata={"format": "pt"})
            (tmp / CARD_NAME).write_text(model_card or make_card(self.config))

        return _atomic_dir_write(Path(save_directory), write)

    @classmethod
    def from_pretrained(cls, name_or_path: str | Path, revision: str | None = None, cache_dir: str | None = None, map_location: str = "cpu"):
        """Load from a local directory, a Hub repo id (with ``revision``), or a zoo name; returns eval mode."""
        from .configuration_advae import ADVAEConfig
        from .modeling_advae import MODEL_CLASSES

        directory = resolve_pretrained(name_or_path, revision, cache_dir)
        raw = read_config_dict(directory)
        try:
            config = ADVAEConfig.from_dict(raw)
        except (TypeError, ValueError) as e:
            raise PretrainedLoadError(f"{directory / CONFIG_NAME} does not describe a valid model: {e}") from e
        target = MODEL_CLASSES[config.model_type] if cls.model_type == "" else cls
        if target.model_type != config.model_type:
            raise PretrainedLoadError(
                f"{name_or_path} holds a {config.model_type.upper()} (config.json model_type={config.model_type!r}); "
                f"load it with advae_hub.{config.model_type.upper()}.from_pretrained"
            )
        model = target(config)
        load_weights(model, directory / WEIGHTS_NAME)
        return model.to(map_location).eval()

    def push_to_hub(self, repo_id: str, token: str | None = None, private: bool = False, revision: str | None = None, commit_message: str = "Upload advae_hub model") -> str:
        from huggingface_hub import HfApi, constants

        if constants.HF_HUB_OFFLINE:
            raise HubUnavailableError("push_to_hub: HF_HUB_OFFLINE is set; unset it on a machine with network access")
        api = HfApi(token=token)
        try:
            api.whoami()
        except Exception as e:
            raise HubUnavailableError(
                f"push_to_hub: not logged in to the Hub or no network ({type(e).__name__}); run `hf auth login` "
                "or pass token=..., on a machine that can reach the Hub"
            ) from e
        api.create_repo(repo_id, private=private, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            self.save_pretrained(Path(tmp) / "model")
            info = api.upload_folder(repo_id=repo_id, folder_path=str(Path(tmp) / "model"), revision=revision, commit_message=commit_message)
        return str(info)
