"""How often the scripted pick expert lifts each object under other grasp settings, on layouts no demo set or
policy study uses (layout seed 9000), with the target position given exactly or ``--offset`` metres off in a
direction that turns from layout to layout (what a policy's reach error does to the same grasp).

    .venv/bin/python experiments/compare_expert_grasps.py --offset 0.012 \
        --grasp centre= depth5=grasp_depth:-0.005 depth7=grasp_depth:-0.007 low6=grasp_height:0.006 low9=grasp_height:0.009

Each ``--grasp`` is ``LABEL=FIELD:VALUE,...`` over ``PickConfig`` fields, applied to the v1.1 expert (canonical
yaw, grasp at the object centre); ``--yaw-zero`` turns the wrist to yaw 0 for every object. Layouts are drawn
with the v1.1 expert's reachability, so every setting sees the same ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from advae_hub.robot import expert as expert_module
from advae_hub.robot.env import TabletopArmEnv
from advae_hub.robot.episodes import CANONICAL_EXPERT, sample_pick_task
from advae_hub.robot.expert import PickConfig, PickExpert, lifted_objects, picked_only
from advae_hub.sim.layout import RELATIONS

LAYOUT_SEED = 9000


def parse_grasp(text: str) -> tuple[str, dict]:
    label, _, fields = text.partition("=")
    names = {f.name for f in dataclasses.fields(PickConfig)}
    kw = {}
    for item in filter(None, fields.split(",")):
        key, _, value = item.partition(":")
        if key not in names:
            raise argparse.ArgumentTypeError(f"{key!r} is not a PickConfig field ({sorted(names)})")
        kw[key] = float(value)
    return label, kw


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["red_cube", "blue_cylinder", "yellow_prism", "pink_half_sphere"])
    p.add_argument("--grasp", nargs="+", type=parse_grasp, default=[("centre", {}), ("low6", {"grasp_height": 0.006})])
    p.add_argument("--layouts", type=int, default=16, help="layouts per object")
    p.add_argument(
        "--offset", type=float, default=0.0, help="metres between the true target position and the one planned for"
    )
    p.add_argument("--yaw-zero", action="store_true", help="grasp every object at wrist yaw 0")
    a = p.parse_args()
    if a.yaw_zero:
        expert_module.grasp_yaw = lambda *args, **kwargs: 0.0
    env = TabletopArmEnv()
    cat = env.cfg.scene.catalog
    for name in a.objects:
        ids = np.array([cat.index(name)])
        for label, kw in a.grasp:
            cfg, ok, t = dataclasses.replace(CANONICAL_EXPERT, **kw), 0, time.perf_counter()
            for i in range(a.layouts):
                layout, target, _ = sample_pick_task(
                    env, LAYOUT_SEED, i, RELATIONS[i % len(RELATIONS)], ids, expert=CANONICAL_EXPERT
                )
                z0 = env.observe().object_poses[:, 2].copy()
                angle = 2 * np.pi * ((i * 0.618) % 1)
                planned = layout.positions.copy()
                planned[target, :2] += a.offset * np.array([np.cos(angle), np.sin(angle)])
                env.layout = dataclasses.replace(layout, positions=planned)  # the expert plans for the shifted target
                try:
                    actions = PickExpert(env, cfg).plan(target)
                finally:
                    env.layout = layout
                for action in actions:
                    env.step(action)
                ok += picked_only(lifted_objects(env, z0), target)
            print(f"{name:18s} {label:10s} {ok:3d} / {a.layouts} lifted  ({time.perf_counter() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
