"""How often a relation policy's head picks the instructed object on the validation layouts' first frames (64 per
split, the layouts ``--layouts-from validation`` rolls out on), for the policy's own head and for the head
refitted with ``SelectionFitConfig(scenes=N, seed=SEED)``; with ``--rule``, how often the box-centre rule (the
object whose box centre lies nearest the relation's direction from the reference's) does instead.

    python reports/policy-study/2026-12-24-head-scenes-validation/head_accuracy.py COND SEED N [N ...]
    python reports/policy-study/2026-12-24-head-scenes-validation/head_accuracy.py COND SEED --rule

The policy is the v1.5 study's ``outputs/policy-study-v1.5/cCOND/relation-sSEED``; one JSON line is printed.
"""

import json
import sys
import time

import numpy as np
import torch

from advae_hub.policies.evaluation import PolicyEvalConfig, held_out_tasks, observation_batch
from advae_hub.policies.selection_fit import SelectionFitConfig, fit_selection_head
from advae_hub.policies.training import load_policy
from advae_hub.robot.env import TabletopArmEnv
from advae_hub.robot.episodes import load_episodes, task_string
from advae_hub.sim.layout import RELATIONS, compute_relations
from advae_hub.studies.policy_study import SHAPE_DEMOS, layout_seed

DIRECTION = {"right": 0.0, "top": 90.0, "left": 180.0, "bottom": -90.0}
torch.set_num_threads(1)
cond, seed = int(sys.argv[1]), int(sys.argv[2])
env = TabletopArmEnv()
tasks = {
    s: held_out_tasks(
        env, PolicyEvalConfig(condition=cond, split=s, seed=layout_seed(seed, "validation"), n_layouts=64)
    )
    for s in ("seen", "unseen")
}
rec = {"condition": cond, "seed": seed}

if sys.argv[3:] == ["--rule"]:
    for s, ts in tasks.items():
        hits = 0
        for layout, relation in ts:
            target = int(compute_relations(env.cfg.scene, layout).target[RELATIONS.index(relation)])
            boxes = env.reset(layout).boxes.reshape(-1, 4)
            centre = (boxes[:, :2] + boxes[:, 2:]) / 2
            angle = np.arctan2(centre[0, 1] - centre[1:, 1], centre[1:, 0] - centre[0, 0])  # image rows grow down
            hits += int(np.argmax(np.cos(angle - np.radians(DIRECTION[relation])))) + 1 == target
        rec[s] = hits / len(ts)
    print(json.dumps({"box_centre_rule": rec}))
    sys.exit()

demos = load_episodes(SHAPE_DEMOS[cond], "v1.1", env=env, progress=False)


def accuracy(policy, pre) -> dict:
    out = {}
    for s, ts in tasks.items():
        hits = 0
        for layout, relation in ts:
            target = int(compute_relations(env.cfg.scene, layout).target[RELATIONS.index(relation)])
            policy.reset()
            pick = int(policy.select_object(pre(observation_batch(env.reset(layout), task_string(relation))))[0])
            hits += pick == target
        out[s] = hits / len(ts)
    return out


policy, pre, _ = load_policy(f"outputs/policy-study-v1.5/c{cond}/relation-s{seed}")
policy.eval()
rec["policy_head"] = accuracy(policy, pre)
for n in (int(x) for x in sys.argv[3:]):
    t = time.time()
    info = fit_selection_head(policy, pre, demos, SelectionFitConfig(scenes=n, seed=seed))
    rec[f"scenes_{n}"] = accuracy(policy, pre) | {"holdout": info["holdout_accuracy"], "fit_s": round(time.time() - t)}
print(json.dumps(rec))
