"""Train a LeRobot policy on recorded episodes and roll it out in the SAPIEN arm scene.

``train_policy`` is a compact loop over LeRobot's own pieces (``make_policy``, the policy's processors, a
``LeRobotDataset`` with action chunks); ``lerobot-train --policy.type=advae_act`` runs the same policy in
LeRobot's trainer (through the ``lerobot_policy_advae_act`` plugin). Closed-loop evaluation is in
``advae_hub.policies.evaluation``; ``lerobot-eval --env.type=advae_tabletop`` runs LeRobot's on the same tasks.

Training resumes: checkpoints (policy weights, optimizer, LR scheduler, RNG, the sampler's place in the data
order, the step) go to ``OUTPUT-training/`` (``advae_hub.train.state.TrainingRun``), so a run killed at any
point and started again with the same arguments finishes with the weights of an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..errors import ConfigError
from ..models import PretrainedLoadError
from ..paths import frames_dir
from ..train.checkpoint import read_checkpoint_meta
from ..train.state import ShuffledBatches, TrainingRun, TrainObjects
from ..utils.io import atomic_dir_write, is_disk_full, remove_stale
from ..utils.progress import progress_bar, quiet_libraries
from .advae_act.configuration_advae_act import DEPRECATED_FIELDS, OLD_PAIR_FEATURES, ADVAEACTConfig
from .relation_pathway import PAIR_EMBEDDINGS

# Config fields that are filled in while the policy is built or do not change training.
_UNTRAINED_FIELDS = (
    "device",
    "input_features",
    "output_features",
    "encoder_arch",
    "image_key",
    "push_to_hub",
    "repo_id",
    "private",
    "tags",
    "license",
)

LR_SCHEDULES = ("cosine", "constant")


def checkpointed_policy_settings(encoded: dict, run: TrainingRun | None = None) -> dict:
    """The policy settings a checkpoint records (the draccus encoding of its config, less ``_UNTRAINED_FIELDS``
    and the deprecated fields). A run whose newest checkpoint was written before ``object_selection`` replaced
    ``use_relation_embeddings`` and ``selection`` (and ``pair_features`` was renamed ``encoder_embedding`` /
    ``box_displacement``) resumes in that checkpoint's spelling of the same settings."""
    policy = {k: v for k, v in encoded.items() if k not in _UNTRAINED_FIELDS and k not in DEPRECATED_FIELDS}
    ckpt = run.latest() if run is not None else None
    saved = ((read_checkpoint_meta(ckpt).get("settings") or {}).get("policy") or {}) if ckpt else {}
    if "use_relation_embeddings" not in saved or "object_selection" not in policy:
        return policy
    old = {k: v for k, v in policy.items() if k != "object_selection"}
    mode = policy["object_selection"]
    old["use_relation_embeddings"] = mode != "none"
    # the pixels-only baseline ignored selection: keep whatever the checkpoint says
    old["selection"] = saved.get("selection", "head") if mode == "none" else mode
    old["pair_features"] = {v: k for k, v in OLD_PAIR_FEATURES.items()}.get(policy["pair_features"])
    return old


@dataclass
class TrainPolicyConfig:
    """``advae-hub train-policy``: train ``policy`` on an episode dataset with ``train_policy``.

    episodes: registered episode dataset (``advae-hub record`` lists them).
    episodes_root: its directory when it is not in the advae_hub cache (``--root``).
    output_dir: where the policy and its processors are saved.
    steps: optimiser steps in all (a resumed run goes on to the same total).
    batch_size: frames per step.
    seed: seeds the policy's initialisation and the order of the frames.
    successful_only: drop the demos in which the scripted expert failed.
    lr_schedule: ``cosine`` (decay to zero over ``steps``) or ``constant``.
    cache_frames: decode every frame of the videos once, into memory, before training, with a frozen pair
        encoder's embeddings of each frame (False: decode and encode each frame when a batch needs it).
    num_workers: DataLoader processes that decode the frames when ``cache_frames`` is off.
    resume: continue an interrupted run from its newest checkpoint in ``OUTPUT_DIR-training`` (False: delete
        those checkpoints and start over).
    checkpoint_every: steps between checkpoints (one is also written every 300 s).
    progress: progress bar.
    policy: the advae_act policy (``--policy.encoder``, ``--policy.freeze_encoder``, ``--policy.dim_model``...;
        the pixels-only baseline is ``--policy.object_selection=none --policy.encoder=null
        --policy.act_sees_images=true``).
    """

    episodes: str = "advae-hub/tabletop-pick"
    episodes_root: str | None = None
    output_dir: str = "outputs/policy"
    steps: int = 2000
    batch_size: int = 8
    seed: int = 0
    successful_only: bool = True
    lr_schedule: str = "cosine"
    cache_frames: bool = True
    num_workers: int = 0
    resume: bool = True
    checkpoint_every: int = 500
    progress: bool = True
    policy: ADVAEACTConfig = field(default_factory=ADVAEACTConfig)

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.num_workers < 0:
            raise ConfigError("steps and batch_size must be >= 1 and num_workers >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")


FRAMES_FILE, ITEMS_FILE = "frames.safetensors", "items.json"


def frames_key(root: str | Path, episodes: list[int] | None, delta_timestamps: dict | None) -> str:
    """The name under ``frames_dir()`` of a demo set's decoded items: its stored files (``image_fingerprint``), the
    episodes kept and the policy's observation and action windows, and the decoder's versions (another PyAV may
    decode other pixels)."""
    import av
    import lerobot

    from ..data.crop_cache import image_fingerprint

    settings = json.dumps(
        {
            "episodes": episodes,
            "delta_timestamps": delta_timestamps,
            "av": av.__version__,
            "lerobot": lerobot.__version__,
        },
        sort_keys=True,
    )
    return f"{image_fingerprint(Path(root))}-{hashlib.sha256(settings.encode()).hexdigest()[:12]}"


def _load_items(folder: Path) -> list[dict] | None:
    if not (folder / ITEMS_FILE).is_file() or not (folder / FRAMES_FILE).is_file():
        return None
    from safetensors.torch import load_file

    meta = json.loads((folder / ITEMS_FILE).read_text())
    tensors = load_file(folder / FRAMES_FILE)
    return [
        {k: tensors[k][i] if k in tensors else meta["values"][k][i] for k in meta["keys"]} for i in range(meta["n"])
    ]


def _store_items(folder: Path, items: list[dict]) -> None:
    """Stack every key's values of the (non-empty) ``items`` into one tensor (strings and numbers go to
    ``items.json``) and write both into ``folder`` atomically; items of another kind or of unequal shapes are not
    stored."""
    from safetensors import SafetensorError
    from safetensors.torch import save_file

    keys = list(items[0])
    if any(list(it) != keys for it in items):
        return
    tensors, values = {}, {}
    try:
        for k in keys:
            if torch.is_tensor(items[0][k]):
                tensors[k] = torch.stack([it[k] for it in items])
            elif all(isinstance(it[k], (str, int, float, bool)) for it in items):
                values[k] = [it[k] for it in items]
            else:
                return
    except RuntimeError:  # unequal shapes
        return
    meta = {"keys": keys, "n": len(items), "values": values}

    def write(tmp: Path) -> None:
        save_file(tensors, tmp / FRAMES_FILE)
        (tmp / ITEMS_FILE).write_text(json.dumps(meta))

    remove_stale(folder.parent, f".{folder.name}.tmp-*")  # left by a killed writer
    try:
        atomic_dir_write(folder, write, replace=False)  # another process may have stored the same frames first
    except (OSError, SafetensorError) as exc:  # safetensors reports a full disk in its own error
        if not is_disk_full(exc):
            raise
        warnings.warn(
            f"decoded frames not stored in {folder.parent}: the disk is full (training goes on)", stacklevel=3
        )


class FrameCache(torch.utils.data.Dataset):
    """Every item of a LeRobotDataset decoded once and kept in memory, images as uint8 (49 kB per 128 px
    frame: the 80-demo set is ~140 MB). Random access into the videos costs a seek and a GOP decode per
    frame, which on a CPU dominates a small policy's training step; after one pass it costs nothing.

    ``store`` (a folder, ``frames_dir() / frames_key(...)`` in ``train_policy``) keeps the decoded items on disk as
    safetensors: the next policy trained on the same demos with the same windows (another seed, another variant)
    loads them instead of decoding the videos again. The folder appears complete or not at all.

    ``embed`` (a function of a list of items, such as a policy's ``pair_embeddings`` after its preprocessor)
    computes features once per item, in chunks of ``embed_chunk`` items (the last chunk takes the remainder), and
    stores them under ``PAIR_EMBEDDINGS``: a frozen pair encoder then runs once per frame instead of once per
    frame and training step, the most expensive part of a relation policy's step on a CPU."""

    def __init__(self, dataset, progress: bool = True, embed=None, embed_chunk: int = 64, store: Path | None = None):
        self.image_keys = list(dataset.meta.camera_keys)
        self.items = _load_items(Path(store)) if store is not None else None
        if self.items is None or len(self.items) != len(dataset):
            self.items = []
            for i in progress_bar(range(len(dataset)), desc="decode frames", unit="frame", disable=not progress):
                item = dict(dataset[i])
                for k in self.image_keys:
                    item[k] = (item[k] * 255.0 + 0.5).clamp(0, 255).to(torch.uint8)
                self.items.append(item)
            if store is not None and self.items:
                _store_items(Path(store), self.items)
        if embed is None:
            return
        starts = list(range(0, len(self.items), embed_chunk))
        if len(starts) > 1 and len(self.items) - starts[-1] < embed_chunk:
            starts.pop()  # the remainder joins the last full chunk: the encoder never sees a tiny batch
        ends = starts[1:] + [len(self.items)]
        for a, b in progress_bar(list(zip(starts, ends)), desc="embed pairs", unit="chunk", disable=not progress):
            features = embed([self[i] for i in range(a, b)])
            if features is None:
                return
            for i, f in zip(range(a, b), features.cpu()):
                self.items[i][PAIR_EMBEDDINGS] = f

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        item = dict(self.items[i])
        for k in self.image_keys:
            item[k] = item[k].float() / 255.0
        return item


def train_policy(
    episodes,
    config,
    output_dir: str | Path,
    steps: int = 200,
    batch_size: int = 8,
    seed: int = 0,
    progress: bool = True,
    successful_only: bool = True,
    cache_frames: bool = True,
    num_workers: int = 0,
    lr_schedule: str = "cosine",
    *,
    resume: bool = True,
    checkpoint_every: int | None = 500,
    checkpoint_every_s: float | None = 300.0,
    training_dir: str | Path | None = None,
) -> Path:
    """Train ``config`` (e.g. an ``ADVAEACTConfig``) on an ``InteractionEpisodes`` dataset; saves the policy
    and its processors (``from_pretrained``-loadable) to ``output_dir`` (atomically) and returns it.

    ``successful_only`` drops the demos in which the scripted expert failed to lift its target (a few percent;
    they would teach the policy to miss). ``cache_frames`` decodes the videos once into memory (``FrameCache``),
    and a policy with a frozen pair encoder gets each frame's pair embeddings computed once there; without it,
    ``num_workers`` processes decode video in the background. ``lr_schedule``: ``cosine`` (decay to zero over
    ``steps``: the last steps refine the reach, which matters for grasping) or ``constant``.

    Checkpoints and the per-step loss history (``history.jsonl``) go to ``training_dir`` (default: a sibling
    ``OUTPUT-training``): after every ``checkpoint_every`` steps, or after the first step that ends
    ``checkpoint_every_s`` seconds or more after the last checkpoint, whichever comes first (``None`` turns a
    rule off). With ``resume`` (the default) a run started again with the same arguments continues from the
    newest complete checkpoint and ends with the same weights as an uninterrupted run; other arguments are
    refused. ``resume=False`` deletes an earlier run's checkpoints and starts over. Once the policy is saved,
    the checkpoints and history.jsonl are removed (the history is in ``train_history.json``)."""
    if lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {lr_schedule!r}")
    import draccus
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401  (registers the policy types)
    import advae_hub.policies.advae_diffusion  # noqa: F401

    torch.manual_seed(seed)
    chosen = episodes.successful_episodes() if successful_only else None
    with quiet_libraries(getattr(episodes, "verbose", None)):
        meta = LeRobotDatasetMetadata(episodes.recipe.name, root=episodes.root)
        ds = LeRobotDataset(
            episodes.recipe.name,
            root=episodes.root,
            video_backend="pyav",
            episodes=chosen,
            delta_timestamps=resolve_delta_timestamps(config, meta),  # the policy's action chunk / observation window
        )
    config.device = "cpu" if not torch.cuda.is_available() else config.device or "cuda"
    out = Path(output_dir)
    beside = out.resolve()
    run = TrainingRun(
        Path(training_dir) if training_dir else beside.with_name(beside.name + "-training"),
        every_steps=checkpoint_every,
        every_s=checkpoint_every_s,
    )
    encoded = draccus.encode(config)
    settings = {
        "policy_type": config.type,
        "policy": checkpointed_policy_settings(encoded, run if resume else None),
        "episodes": f"{episodes.recipe.name}@{episodes.recipe.version}",
        "demos": chosen,
        "steps": steps,
        "batch_size": batch_size,
        "seed": seed,
        "successful_only": successful_only,
        "cache_frames": cache_frames,
        "lr_schedule": lr_schedule,
    }
    if resume:
        run.check(settings)  # refuse other settings before building the policy and decoding the frames
    policy = make_policy(config, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(config, dataset_stats=ds.meta.stats)
    opt = torch.optim.AdamW(
        policy.get_optim_params(), lr=config.optimizer_lr, weight_decay=config.optimizer_weight_decay
    )
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, (lambda k: 0.5 * (1 + math.cos(math.pi * k / steps))) if lr_schedule == "cosine" else (lambda k: 1.0)
    )
    collate = torch.utils.data.default_collate
    embed = None
    if hasattr(policy, "pair_embeddings"):

        def embed(items):
            return policy.pair_embeddings(pre(collate(items)))

    if cache_frames:
        store = frames_dir() / frames_key(episodes.root, chosen, ds.delta_timestamps)
        data = FrameCache(ds, progress, embed=embed, store=store)
    else:
        data = ds
    num_workers = 0 if cache_frames else num_workers
    # The order of DataLoader(shuffle=True, generator=Generator().manual_seed(seed)), with its place saved; the
    # loader's own generator only seeds workers (that have no randomness to draw).
    sampler = ShuffledBatches(len(data), batch_size, torch.Generator().manual_seed(seed))
    loader = torch.utils.data.DataLoader(
        data,
        batch_sampler=sampler,
        num_workers=num_workers,
        generator=torch.Generator().manual_seed(seed),
        persistent_workers=num_workers > 0,
    )
    if hasattr(policy, "calibrate_selection"):
        # The selection head's feature statistics from up to 1024 training frames, drawn with their own generator
        # (the data order and the global RNG are untouched; a resumed run recomputes them, then loads its own).
        pick = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed))[:1024].tolist()
        policy.calibrate_selection(pre(collate([data[i] for i in pick[j : j + 64]])) for j in range(0, len(pick), 64))
    objects = TrainObjects(
        modules={"policy": policy},
        optimizers={"optimizer": opt},
        schedulers={"lr": sched},
        stateful={"sampler": sampler},
        device=config.device,
    )
    counters = run.start(objects, settings, resume=resume) or {"step": 0, "seconds": 0.0}
    policy.train()
    step, seconds, t0 = counters["step"], counters["seconds"], time.perf_counter()
    bar = progress_bar(total=steps, initial=step, desc=f"train {config.type}", unit="step", disable=not progress)
    while step < steps:
        for batch in loader:
            loss, info = policy.forward(pre(batch))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            sampler.advance()
            record = {"step": step, "loss": loss.item(), **info}
            run.log(record)
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{record['loss']:.3f}")
            if step >= steps:
                break
            if run.due(step):
                seconds, t0 = seconds + time.perf_counter() - t0, time.perf_counter()
                run.save(step, objects, {"seconds": seconds})
    bar.close()
    seconds += time.perf_counter() - t0
    run.close()
    history = run.history()

    card = {
        "episodes": f"{episodes.recipe.name}@{episodes.recipe.version}",
        "demos": ds.num_episodes,
        "frames": len(ds),
        "steps": steps,
        "batch_size": batch_size,
        "seed": seed,
        "lr_schedule": lr_schedule,
    }

    def write(tmp: Path) -> None:
        policy.save_pretrained(tmp, card_kwargs=card)  # with its model card, README.md
        pre.save_pretrained(tmp)
        post.save_pretrained(tmp)
        (tmp / "train_history.json").write_text(
            json.dumps({"history": history, "seconds": seconds, "episodes": chosen, "frames": len(ds)})
        )

    atomic_dir_write(out, write)  # a half-written policy directory never looks complete
    run.remove()
    return out


def load_policy(path: str | Path):
    """(policy, preprocessor, postprocessor) from a directory written by ``train_policy``."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401  (registers the policy types)
    import advae_hub.policies.advae_diffusion  # noqa: F401

    if not (Path(path) / "config.json").is_file():
        raise PretrainedLoadError(f"{path} is not a policy directory written by train_policy (it has no config.json)")
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu" if not torch.cuda.is_available() else cfg.device
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path))
    return policy, pre, post
