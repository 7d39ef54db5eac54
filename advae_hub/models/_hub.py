"""Hub persistence on ``huggingface_hub.PyTorchModelHubMixin``: ``save_pretrained`` / ``from_pretrained`` /
``push_to_hub`` with ``config.json`` + ``model.safetensors`` + a generated model card, and zoo names.

What we add to the mixin: saves are atomic (a reader never sees half a checkpoint), weights are loaded from
safetensors only with every mismatch named (pickles are refused, never unpickled), and a zoo name resolves as
``load_dataset`` resolves a dataset: local zoo cache, then the weights shipped with the package, then the
entry's Hub repo, then a build from its recipe.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch
from huggingface_hub import ModelCard, ModelCardData, PyTorchModelHubMixin, constants, snapshot_download
from safetensors import safe_open
from safetensors.torch import save_file

from ..errors import AdvaeHubError
from ..utils.io import atomic_dir_write

CONFIG_NAME = constants.CONFIG_NAME  # config.json
WEIGHTS_NAME = constants.SAFETENSORS_SINGLE_FILE  # model.safetensors
CARD_NAME = "README.md"
_PICKLED = ("pytorch_model.bin", "model.pt", "model.pth", "model.ckpt", "pytorch_model.pt")
log = logging.getLogger(__name__)


class PretrainedLoadError(AdvaeHubError, RuntimeError):
    """A checkpoint directory is incomplete or does not fit the architecture, or a name cannot be resolved."""


class HubUnavailableError(AdvaeHubError, RuntimeError):
    """The Hub cannot be used from here: offline mode, no network or no token."""


def _complete(directory: Path) -> bool:
    return (directory / CONFIG_NAME).is_file() and (directory / WEIGHTS_NAME).is_file()


def resolve_pretrained(
    name_or_path: str | Path,
    *,
    revision: str | None = None,
    cache_dir=None,
    token=None,
    force_download: bool = False,
    local_files_only: bool = False,
    build: bool = True,
) -> Path:
    """A directory with config.json + model.safetensors for a local directory, a zoo name or a Hub repo id.

    Zoo names: the local zoo cache, then the weights shipped with the package (``zoo.SHIPPED_WEIGHTS``), then
    the entry's Hub repo, then (``build=True`` and not ``local_files_only``) a build from the entry's recipe with
    the reference build's seed.
    """
    from . import zoo

    name = str(name_or_path)
    p = Path(name_or_path)
    if p.is_dir():
        return p
    repo_id, rev = name, revision
    if zoo.is_zoo_name(name):
        local = zoo.installed_path(name)
        if _complete(local) and not force_download:
            return local
        entry = zoo.get_zoo_entry(name)
        repo_id, rev = entry.hub_repo_id, revision or entry.hub_revision
        shipped = None if force_download or rev != entry.hub_revision else zoo.shipped_path(name)
        if shipped is not None:
            return shipped
    elif p.exists() or name.startswith((".", "/")) or name.count("/") != 1:
        hint = ""
        if "/" not in name:
            try:
                zoo.get_zoo_entry(name)
            except KeyError as e:  # names the closest zoo models
                hint = f"; {e.args[0]}"
        raise PretrainedLoadError(
            f"{name} is neither a directory with {CONFIG_NAME} and {WEIGHTS_NAME}, a zoo name "
            f"nor a Hub repo id (owner/name){hint}"
        )
    try:
        return Path(
            snapshot_download(
                repo_id,
                revision=rev,
                cache_dir=cache_dir,
                token=token,
                force_download=force_download,
                local_files_only=local_files_only,
                allow_patterns=[CONFIG_NAME, WEIGHTS_NAME, CARD_NAME],
            )
        )
    except Exception as e:
        why = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        if zoo.is_zoo_name(name):
            if local_files_only or not build:
                raise PretrainedLoadError(
                    f"zoo model {name!r} is not in the local zoo cache ({zoo.installed_path(name)}) nor the Hub cache "
                    f"({why}); local_files_only=True never builds: build it with `advae-hub zoo build {name}`"
                ) from e
            log.info("%s: not cached and the Hub is unreachable (%s)", name, why)
            return zoo.build(name)
        raise PretrainedLoadError(f"could not resolve {name!r} (revision {rev}) locally or on the Hub: {why}") from e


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


def load_weights(model: torch.nn.Module, path: Path, strict: bool = True) -> None:
    """Load safetensors weights, naming every missing, unexpected or mis-shaped tensor."""
    want = model.state_dict()
    try:
        with safe_open(str(path), framework="pt") as f:
            got = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118  (safe_open is no mapping)
    except Exception as e:
        raise PretrainedLoadError(f"{path} is not a readable safetensors file: {e}") from e
    # Training-state buffers added after weights were first published (the adversary's blind bound, the
    # pseudo-label frequencies) start empty when an older file lacks them, as they would in a new run.
    optional = ("blind.mean_image", "blind.count", "pseudo_labels.frequencies")
    missing = sorted(k for k in set(want) - set(got) if k not in optional)
    unexpected = sorted(set(got) - set(want))
    shapes = [
        f"{k}: file {tuple(got[k].shape)} vs model {tuple(want[k].shape)}"
        for k in want
        if k in got and got[k].shape != want[k].shape
    ]
    if strict and (missing or unexpected) or shapes:
        parts = []
        if missing:
            parts.append(f"missing tensors {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected tensors {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append("wrong shapes " + "; ".join(shapes[:5]))
        raise PretrainedLoadError(f"{path} does not fit the architecture in config.json: " + ", ".join(parts))
    model.load_state_dict({k: v for k, v in got.items() if k in want}, strict=False)


class HubMixin(
    PyTorchModelHubMixin,
    library_name="advae_hub",
    license="apache-2.0",
    tags=["advae_hub", "robotics", "spatial-relations", "representation-learning"],
):
    """``PyTorchModelHubMixin`` for modules with a dataclass ``config`` (``to_dict`` / ``from_dict``)."""

    def _save_pretrained(self, save_directory: Path) -> None:
        (save_directory / CONFIG_NAME).write_text(json.dumps(self.config.to_dict(), indent=2))
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(save_directory / WEIGHTS_NAME), metadata={"format": "pt"})

    def save_pretrained(
        self,
        save_directory: str | Path,
        *,
        model_card: str | None = None,
        push_to_hub: bool = False,
        repo_id: str | None = None,
        config: dict | None = None,
        model_card_kwargs: dict | None = None,
        **push_to_hub_kwargs,
    ) -> Path:
        """Write config.json, model.safetensors and README.md (the model card) atomically; returns the folder.
        ``config`` is ignored: config.json is always the model's own ``config`` (the mixin's push passes it)."""

        def write(tmp: Path) -> None:
            if model_card is not None:
                (tmp / CARD_NAME).write_text(model_card)
            PyTorchModelHubMixin.save_pretrained(self, tmp, model_card_kwargs=model_card_kwargs)

        out = atomic_dir_write(Path(save_directory), write)
        if push_to_hub:
            self.push_to_hub(repo_id or out.name, **push_to_hub_kwargs)
        return out

    def generate_model_card(self, *args, model_name: str | None = None, **kwargs) -> ModelCard:
        """The model card: the mixin's metadata, the datasets, a ``model-index`` of the measured figures
        (named ``model_name``, default ``card.model_name(config)``) and ``card.model_card``'s text."""
        from . import card

        data = ModelCardData(**self._hub_mixin_info.model_card_data.to_dict())
        if self.config.dataset:
            data.datasets = [self.config.dataset]
        results = card.eval_results(self.config)
        if results:
            data.model_name = model_name or card.model_name(self.config)
            data.eval_results = results
        return ModelCard(f"---\n{data.to_yaml()}\n---\n\n{card.model_card(self.config)}")

    @classmethod
    def from_pretrained(
        cls,
        pretrained_model_name_or_path: str | Path,
        *,
        force_download: bool = False,
        token=None,
        cache_dir=None,
        local_files_only: bool = False,
        revision: str | None = None,
        map_location: str = "cpu",
        strict: bool = True,
        build: bool = True,
        **model_kwargs,
    ):
        """Load from a local directory, a Hub repo id (``revision``, ``token``, ``cache_dir``,
        ``local_files_only`` as in huggingface_hub) or a zoo name; returns the model in eval mode.

        A zoo name missing from the caches is built from its recipe (``build=False`` or
        ``local_files_only=True`` refuse instead)."""
        directory = resolve_pretrained(
            pretrained_model_name_or_path,
            revision=revision,
            cache_dir=cache_dir,
            token=token,
            force_download=force_download,
            local_files_only=local_files_only,
            build=build,
        )
        return cls._from_pretrained(
            model_id=str(directory),
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
            map_location=map_location,
            strict=strict,
            name=str(pretrained_model_name_or_path),
            **model_kwargs,
        )

    @classmethod
    def _from_pretrained(
        cls, *, model_id: str, map_location: str = "cpu", strict: bool = True, name: str | None = None, **_hub_kwargs
    ):
        from .configuration_advae import ADVAEConfig
        from .modeling_advae import MODEL_CLASSES

        directory = Path(model_id)
        raw = read_config_dict(directory)
        try:
            config = ADVAEConfig.from_dict(raw)
        except (TypeError, ValueError) as e:
            raise PretrainedLoadError(f"{directory / CONFIG_NAME} does not describe a valid model: {e}") from e
        target = MODEL_CLASSES[config.model_type] if cls.model_type == "" else cls
        if target.model_type != config.model_type:
            raise PretrainedLoadError(
                f"{name or model_id} holds a {config.model_type.upper()} (config.json model_type={config.model_type!r}); "
                f"load it with advae_hub.{config.model_type.upper()}.from_pretrained"
            )
        model = target(config)
        load_weights(model, directory / WEIGHTS_NAME, strict=strict)
        return model.to(map_location).eval()

    def push_to_hub(
        self,
        repo_id: str,
        *,
        token: str | None = None,
        private: bool | None = None,
        commit_message: str = "Upload advae_hub model",
        **kwargs,
    ) -> str:
        """Create ``repo_id`` if needed and upload the saved model in one commit (huggingface_hub's own path)."""
        if constants.HF_HUB_OFFLINE:
            raise HubUnavailableError("push_to_hub: HF_HUB_OFFLINE is set; unset it on a machine with network access")
        try:
            return str(
                PyTorchModelHubMixin.push_to_hub(
                    self, repo_id, token=token, private=private, commit_message=commit_message, **kwargs
                )
            )
        except Exception as e:
            raise HubUnavailableError(
                f"push_to_hub {repo_id}: {type(e).__name__}: {e}; log in with `hf auth login` or pass "
                "token=..., on a machine that can reach the Hub"
            ) from e
