"""Lifted, then dropped? A saved policy rolled out with the instructed object given (oracle selection) on a
study's held-out layouts: per rollout, the target's highest rise, the step it first rose 5 cm, its rise at the end
and the widest gripper command after step 36 (where the v1.0 demonstrations end).

    python lifted_then_dropped.py POLICY_DIR CONDITION SPLIT N_LAYOUTS SEED OUT.json
    python lifted_then_dropped.py outputs/policy-study-v1.4-c1/c1/relation-s0 1 seen 64 0 drop_c1_seen_s0.json
"""

import json
import sys

import numpy as np
import torch

from advae_hub.policies.evaluation import observation_batch
from advae_hub.policies.training import load_policy
from advae_hub.robot.env import EE_DIM, TabletopArmEnv
from advae_hub.robot.episodes import held_out_task, task_string
from advae_hub.studies.policy_study import layout_seed

torch.set_num_threads(1)

pol_dir, cond, split, n, seed = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
env = TabletopArmEnv()
policy, pre, post = load_policy(pol_dir)
policy.config.object_selection = "oracle"
out = []
for i in range(n):
    t = held_out_task(env, cond, split, i, layout_seed(seed) + 0)
    obs = env.reset(t.layout)
    z0 = obs.object_poses[:, 2].copy()
    policy.reset()
    rises, grip = [], []
    for _ in range(50):
        b = observation_batch(
            obs, task_string(t.relation), t.target, getattr(policy.config, "target_feature", "observation.target_index")
        )
        with torch.no_grad():
            a = post(policy.select_action(pre(b))).squeeze(0).cpu().numpy()
        grip.append(float(a[-1]))
        obs = env.step_ee(a) if a.shape == (EE_DIM,) else env.step(a)
        rises.append((obs.object_poses[:, 2] - z0).tolist())
    r = np.asarray(rises)
    tgt = r[:, t.target]
    others = np.delete(r, t.target, axis=1)
    first = int(np.argmax(tgt >= 0.05)) if (tgt >= 0.05).any() else None
    out.append(
        dict(
            i=i,
            relation=t.relation,
            max_rise=float(tgt.max()),
            first_lift_step=first,
            end_rise=float(tgt[-1]),
            other_lifted_end=bool((others[-1] >= 0.05).any()),
            other_lifted_ever=bool((others >= 0.05).any()),
            grip_after_36=max(grip[36:]),
        )
    )
    o = out[-1]
    print(
        i,
        t.relation,
        "max %.3f first %s end %.3f grip>36 %.3f other %s"
        % (o["max_rise"], first, o["end_rise"], o["grip_after_36"], o["other_lifted_end"]),
        flush=True,
    )
with open(sys.argv[6], "w") as f:
    json.dump(out, f, indent=1)
succ_end = sum(o["end_rise"] >= 0.05 and not o["other_lifted_end"] for o in out)
ever = sum(o["max_rise"] >= 0.05 for o in out)
print("success at the end", succ_end, "/", n, "| target lifted >= 5 cm at some step", ever, "/", n)
for rel in ("left", "right", "top", "bottom"):
    s = [o for o in out if o["relation"] == rel]
    print(
        rel,
        sum(o["end_rise"] >= 0.05 and not o["other_lifted_end"] for o in s),
        sum(o["max_rise"] >= 0.05 for o in s),
        len(s),
    )
