"""Train a LeRobot policy on recorded episodes and roll it out in the SAPIEN arm scene.

``train_policy`` is a compact loop over LeRobot's own pieces (``make_policy``, the policy's processors, a
``LeRobotDataset`` with action chunks); ``lerobot-train --policy.type=advae_act
--policy.discover_packages_path=advae_hub.policies.advae_act`` runs the same policy in LeRobot's trainer.
``rollout`` runs a policy closed-loop on a layout and reports whether it lifted the instructed object.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm


def train_policy(episodes, config, output_dir: str | Path, steps: int = 200, batch_size: int = 8, seed: int = 0,
                 progress: bool = True) -> Path:
    """Train ``config`` (e.g. an ``ADVAEACTConfig``) on an ``InteractionEpisodes`` dataset; saves the policy
    and its processors (``from_pretrained``-loadable) to ``output_dir`` and returns it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401  (registers the policy type)

    torch.manual_seed(seed)
    fps = episodes.recipe.env.control_hz
    ds = LeRobotDataset(episodes.recipe.name, root=episodes.root, video_backend="pyav",
                        delta_timestamps={"action": [i / fps for i in range(config.chunk_size)]})
    config.device = "cpu" if not torch.cuda.is_available() else config.device or "cuda"
    policy = make_policy(config, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(config, dataset_stats=ds.meta.stats)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr, weight_decay=config.optimizer_weight_decay)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, drop_last=True,
                                         generator=torch.Generator().manual_seed(seed))
    policy.train()
    history, step, t0 = [], 0, time.perf_counter()
    bar = tqdm(total=steps, desc=f"train {config.type}", unit="step", disable=not progress)
    while step < steps:
        for batch in loader:
            loss, info = policy.forward(pre(batch))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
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
    import json
    import shutil

    (tmp / "train_history.json").write_text(json.dumps({"history": history, "seconds": time.perf_counter() - t0}))
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)  # a half-written policy directory never looks complete
    return out


def load_policy(path: str | Path):
    """(policy, preprocessor, postprocessor) from a directory written by ``train_policy``."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import advae_hub.policies.advae_act  # noqa: F401

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu" if not torch.cuda.is_available() else cfg.device
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path))
    return policy, pre, post


def rollout(policy, pre, post, env, layout, relation: str, max_steps: int = 50, info: dict | None = None) -> tuple[bool, list[np.ndarray]]:
    """Run the policy from the home pose; success = the instructed object, and only it, is lifted 5 cm.
    ``info`` (a dict) receives ``selected_correct`` for policies with a selection head (first frame)."""
    from ..robot.episodes import task_string
    from ..robot.expert import lifted_objects
    from ..sim.layout import RELATIONS, compute_relations

    target = int(compute_relations(env.cfg.scene, layout).target[RELATIONS.index(relation)])
    obs = env.reset(layout)
    z0 = obs.object_poses[:, 2].copy()
    policy.reset()
    frames = [obs.image]
    for _ in range(max_steps):
        batch = {
            "observation.images.front": torch.from_numpy(obs.image).permute(2, 0, 1).float() / 255.0,
            "observation.state": torch.from_numpy(obs.state),
            "observation.boxes": torch.from_numpy(obs.boxes.reshape(-1)),
            "task": task_string(relation),
        }
        with torch.no_grad():
            if info is not None and getattr(policy.config, "use_relation_embeddings", False) and "selected_correct" not in info:
                info["selected_correct"] = int(policy.select_object(pre(dict(batch)))) == target
            action = post(policy.select_action(pre(batch)))
        obs = env.step(action.squeeze(0).cpu().numpy())
        frames.append(obs.image)
    return list(lifted_objects(env, z0)) == [target], frames


def evaluate_policy(path: str | Path, n_layouts: int = 20, relation: str = "top", seed: int = 1000, max_steps: int = 50,
                    env=None, progress: bool = True, frames_dir: str | Path | None = None) -> dict:
    """Success rate of a saved policy on ``n_layouts`` held-out layouts (seeds the demos never used); saves
    a frame strip of the first rollouts to ``frames_dir``."""
    from ..robot.env import TabletopArmEnv
    from ..sim.layout import sample_layout, scene_rng

    policy, pre, post = load_policy(path)
    env = env or TabletopArmEnv()
    wins, strips, picks = [], [], []
    for i in tqdm(range(n_layouts), desc=f"eval {Path(path).name}", unit="rollout", disable=not progress):
        info: dict = {}
        ok, frames = rollout(policy, pre, post, env, sample_layout(env.cfg.scene, scene_rng(seed, i)), relation, max_steps, info)
        wins.append(ok)
        if "selected_correct" in info:
            picks.append(info["selected_correct"])
        if i < 3:
            strips.append(np.concatenate(frames[:: max(1, len(frames) // 6)][:6], axis=1))
    if frames_dir:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        Path(frames_dir).mkdir(parents=True, exist_ok=True)
        plt.imsave(Path(frames_dir) / f"{Path(path).name}_rollouts.png", np.concatenate(strips, axis=0))
    rate = float(np.mean(wins))
    return {"policy": str(path), "relation": relation, "n_layouts": n_layouts, "success_rate": rate,
            "binomial_se": float(np.sqrt(rate * (1 - rate) / n_layouts)),
            "head_selection_accuracy": float(np.mean(picks)) if picks else None}
