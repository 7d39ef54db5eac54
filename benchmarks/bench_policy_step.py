"""Benchmark: a relation policy's training step with the frozen pair encoder's embeddings computed once per frame
(``FrameCache(embed=...)``, what ``train_policy`` does) against cutting and encoding the pair crops at every step,
side by side in one run, for both policy families of the policy study (advae_act and advae_diffusion, the study's
``relation`` and ``relation-dp`` configs on the zoo encoder).

Both time the same steps (forward, backward, AdamW) of the same policy on the same batches of decoded frames of the
same demos; only the cached embeddings differ. It also prints the one-off cost of computing them, per frame, and
the largest difference between the two losses, and the time to decode the frames from the videos against loading
them from the frames ``train_policy`` stores (``FrameCache(store=...)``). It ends with
``RATIO policy_step_<family> <uncached / cached>`` and ``RATIO frames_<family> <decoded / loaded>``.

    .venv/bin/python benchmarks/bench_policy_step.py [--episodes advae-hub/tabletop-pick-c1-shapes] [--demos 12]
        [--steps 60] [--threads 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", default="advae-hub/tabletop-pick-c1-shapes")
    ap.add_argument("--version", default="v1.1")
    ap.add_argument("--demos", type=int, default=12, help="episodes decoded (the step does not depend on it)")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the study runs one per process)")
    ap.add_argument("--encoder", default="advae-tabletop")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from advae_hub.policies.relation_pathway import PAIR_EMBEDDINGS
    from advae_hub.policies.training import FrameCache
    from advae_hub.robot.episodes import load_episodes
    from advae_hub.studies.policy_study import variant_config
    from advae_hub.utils.hardware import cpu_kind

    episodes = load_episodes(args.episodes, args.version)
    collate = torch.utils.data.default_collate
    print(f"CPU kind {cpu_kind().label}, {args.threads} thread(s), batch {args.batch_size}, {args.steps} steps each")
    ratios = {}
    stores = tempfile.TemporaryDirectory()  # the frames each family stores, removed at exit
    for family, variant in (("act", "relation"), ("diffusion", "relation-dp")):
        cfg = variant_config(variant, args.encoder, act_images=False)
        cfg.device = "cpu"
        ds = LeRobotDataset(
            episodes.recipe.name,
            root=episodes.root,
            video_backend="pyav",
            episodes=episodes.successful_episodes()[: args.demos],
            delta_timestamps=resolve_delta_timestamps(cfg, episodes.lerobot.meta),
        )
        torch.manual_seed(0)
        policy = make_policy(cfg, ds_meta=ds.meta)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
        frames = FrameCache(ds, progress=False, store=Path(stores.name) / family)  # decoded and stored
        t = time.perf_counter()
        cached = FrameCache(
            ds, progress=False, embed=lambda items, p=policy, f=pre: p.pair_embeddings(f(collate(items)))
        )
        embed_s = time.perf_counter() - t
        t = time.perf_counter()
        FrameCache(ds, progress=False)
        decode_s = time.perf_counter() - t
        embed_s -= decode_s  # less the decoding both caches do
        t = time.perf_counter()
        FrameCache(ds, progress=False, store=Path(stores.name) / family)
        load_s = time.perf_counter() - t
        order = torch.randperm(len(frames), generator=torch.Generator().manual_seed(0))
        batches = [
            order[i : i + args.batch_size].tolist() for i in range(0, args.steps * args.batch_size, args.batch_size)
        ]
        batches = [b for b in batches if len(b) == args.batch_size]
        policy.calibrate_selection([pre(collate([frames[i] for i in batches[0]]))])
        start = {k: v.clone() for k, v in policy.state_dict().items()}
        seconds, losses = {}, {}
        for name, data in (("encoded every step", frames), ("cached embeddings", cached)):
            policy.load_state_dict(start)
            opt = torch.optim.AdamW(policy.get_optim_params(), lr=cfg.optimizer_lr)
            policy.train()
            torch.manual_seed(0)
            t = time.perf_counter()
            for b in batches:
                loss, _ = policy.forward(pre(collate([data[i] for i in b])))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            seconds[name] = time.perf_counter() - t
            losses[name] = loss.item()
        assert PAIR_EMBEDDINGS in cached[0]
        slow, fast = seconds["encoded every step"], seconds["cached embeddings"]
        n = len(batches)
        print(
            f"{family}: {len(frames)} items; encoded every step {1e3 * slow / n:.1f} ms/step, cached embeddings "
            f"{1e3 * fast / n:.1f} ms/step; embedding them once took {embed_s:.1f} s "
            f"({1e3 * embed_s / len(frames):.2f} ms/item); last loss {losses['encoded every step']:.6f} vs "
            f"{losses['cached embeddings']:.6f}"
        )
        print(
            f"{family}: decoding the {len(frames)} items from the videos took {decode_s:.1f} s, loading them from "
            f"the stored frames {load_s:.2f} s"
        )
        ratios[f"policy_step_{family}"] = slow / fast
        ratios[f"frames_{family}"] = decode_s / load_s
    for name, r in ratios.items():
        print(f"RATIO {name} {r:.3f}")


if __name__ == "__main__":
    main()
