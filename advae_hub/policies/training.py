"""Train a LeRobot policy on recorded episodes and roll it out in the SAPIEN arm scene.

``train_policy`` is a compact loop over LeRobot's own pieces (``make_policy``, the policy's processors, a
``LeRobotDataset`` with action chunks); ``lerobot-train --policy.type=advae_act`` runs the same policy in
LeRobot's trainer (through the ``lerobot_policy_advae_act`` plugin). Closed-loop evaluation is in
``advae_hub.policies.evaluation``; ``lerobot-eval --env.type=advae_tabletop`` runs LeRobot's on the same tasks.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm.auto import tqdm

from ..errors import ConfigError
from ..models import PretrainedLoadError
from ..utils.progress import quiet_libraries
from .advae_act.configuration_advae_act import ADVAEACTConfig

LR_SCHEDULES = ("cosine", "constant")


@dataclass
class TrainPolicyConfig:
    """``advae-hub train-policy``: train ``policy`` on an episode dataset with ``train_policy``.

    episodes: registered episode dataset (``advae-hub record`` lists them).
    output_dir: where the policy and its processors are saved.
    steps / batch_size / seed: the training loop.
    successful_only: drop the demos in which the scripted expert failed.
    lr_schedule: ``cosine`` (decay to zero over ``steps``) or ``constant``.
    cache_frames / num_workers: decode the videos once into memory, or in ``num_workers`` processes.
    progress: progress bar.
    policy: the advae_act policy (``--policy.encoder``, ``--policy.freeze_encoder``, ``--policy.dim_model``...;
        the pixels-only baseline is ``--policy.use_relation_embeddings=false --policy.encoder=null
        --policy.act_sees_images=true``).
    """

    episodes: str = "advae-hub/tabletop-pick"
    output_dir: str = "outputs/policy"
    steps: int = 2000
    batch_size: int = 8
    seed: int = 0
    successful_only: bool = True
    lr_schedule: str = "cosine"
    cache_frames: bool = True
    num_workers: int = 0
    progress: bool = True
    policy: ADVAEACTConfig = field(default_factory=ADVAEACTConfig)

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.num_workers < 0:
            raise ConfigError("steps and batch_size must be >= 1 and num_workers >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")


class FrameCache(torch.utils.data.Dataset):
    """Every item of a LeRobotDataset decoded once and kept in memory, images as uint8 (49 kB per 128 px
    frame: the 80-demo set is ~140 MB). Random access into the videos costs a seek and a GOP decode per
    frame, which on a CPU dominates a small policy's training step; after one pass it costs nothing."""

    def __init__(self, dataset, progress: bool = True):
        self.image_keys = list(dataset.meta.camera_keys)
        self.items = []
        for i in tqdm(range(len(dataset)), desc="decode frames", unit="frame", disable=not progress):
            item = dict(dataset[i])
            for k in self.image_keys:
                item[k] = (item[k] * 255.0 + 0.5).clamp(0, 255).to(torch.uint8)
            self.items.append(item)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        item = dict(self.items[i])
        for k in self.image_keys:
            item[k] = item[k].float() / 255.0
        return item


def train_policy(episodes, config, output_dir: str | Path, steps: int = 200, batch_size: int = 8, seed: int = 0,
                 progress: bool = True, successful_only: bool = True, cache_frames: bool = True, num_workers: int = 0,
                 lr_schedule: str = "cosine") -> Path:
    """Train ``config`` (e.g. an ``ADVAEACTConfig``) on an ``InteractionEpisodes`` dataset; saves the policy
    and its processors (``from_pretrained``-loadable) to ``output_dir`` and returns it.

    ``successful_only`` drops the demos in which the scripted expert failed to lift its target (a few percent;
    they would teach the policy to miss). ``cache_frames`` decodes the videos once into memory (``FrameCache``);
    without it, ``num_workers`` processes decode video in the background. ``lr_schedule``: ``cosine`` (decay to
    zero over ``steps``: the last steps refine the reach, which matters for grasping) or ``constant``."""
    if lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {lr_schedule!r}")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401  (registers the policy type)

    torch.manual_seed(seed)
    fps = episodes.recipe.env.control_hz
    chosen = episodes.successful_episodes() if successful_only else None
    with quiet_libraries(getattr(episodes, "verbose", None)):
        ds = LeRobotDataset(episodes.recipe.name, root=episodes.root, video_backend="pyav", episodes=chosen,
                            delta_timestamps={"action": [i / fps for i in range(config.chunk_size)]})
    config.device = "cpu" if not torch.cuda.is_available() else config.device or "cuda"
    policy = make_policy(config, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(config, dataset_stats=ds.meta.stats)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr, weight_decay=config.optimizer_weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, (lambda k: 0.5 * (1 + math.cos(math.pi * k / steps))) if lr_schedule == "cosine" else (lambda k: 1.0))
    data = FrameCache(ds, progress) if cache_frames else ds
    num_workers = 0 if cache_frames else num_workers
    loader = torch.utils.data.DataLoader(data, batch_size=batch_size, shuffle=True, drop_last=True, num_workers=num_workers,
                                         generator=torch.Generator().manual_seed(seed), persistent_workers=num_workers > 0)
    policy.train()
    history, step, t0 = [], 0, time.perf_counter()
    bar = tqdm(total=steps, desc=f"train {config.type}", unit="step", disable=not progress)
    while step < steps:
        for batch in loader:
            loss, info = policy.forward(pre(batch))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            history.append({"step": step, "loss": loss.item(), **info})
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{history[-1]['loss']:.3f}")
            if step >= steps:
                break
    bar.close()
    out = Path(output_dir)
    tmp = out.with_name(out.name + ".tmp")
    policy.save_pretrained(tmp)
    pre.save_pretrained(tmp)
    post.save_pretrained(tmp)
    (tmp / "train_history.json").write_text(json.dumps({"history": history, "seconds": time.perf_counter() - t0,
                                                        "episodes": chosen, "frames": len(ds)}))
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)  # a half-written policy directory never looks complete
    return out


def load_policy(path: str | Path):
    """(policy, preprocessor, postprocessor) from a directory written by ``train_policy``."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401

    if not (Path(path) / "config.json").is_file():
        raise PretrainedLoadError(f"{path} is not a policy directory written by train_policy (it has no config.json)")
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu" if not torch.cuda.is_available() else cfg.device
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path))
    return policy, pre, post
