"""Closed-loop rollouts (advae_hub.policies.evaluation): what a rollout records about the instructed object."""

import numpy as np
import torch

from advae_hub.policies.evaluation import PolicyEvalConfig, held_out_tasks, rollout, summarize_rollouts
from advae_hub.robot import episodes as E


class ScriptedPolicy:
    """A fixed action sequence played as a policy: the expert's pick, then the gripper opened above the table."""

    def __init__(self, actions):
        self.actions, self.k = [np.asarray(a, dtype=np.float32) for a in actions], 0
        self.config = None

    def reset(self):
        self.k = 0

    def select_action(self, batch):
        a = self.actions[min(self.k, len(self.actions) - 1)]
        self.k += 1
        return torch.from_numpy(a)[None]


def test_a_rollout_that_lifts_the_object_and_lets_go_is_a_drop_not_a_miss(arm_env):
    expert = E.get_episode_recipe("advae-hub/tabletop-pick-c1", "v1.3").expert
    layout, target, pick = E.sample_pick_task(arm_env, 9000, 3, "left", None, expert=expert)
    let_go = pick[-1].copy()
    let_go[-1] = 0.04  # open
    policy = ScriptedPolicy(list(pick) + [let_go] * 10)

    def identity(b):
        return b

    dropped = rollout(policy, identity, identity, arm_env, layout, "left", max_steps=len(pick) + 10)
    assert not dropped.success and dropped.lifted == [] and dropped.lifted_during == [target]
    held = rollout(ScriptedPolicy(pick), identity, identity, arm_env, layout, "left", max_steps=len(pick))
    assert held.success and held.lifted == held.lifted_during == [target]
    summary = summarize_rollouts([dropped, held])
    assert summary["success_rate"] == 0.5 and summary["lifted_then_dropped_rate"] == 0.5


def test_held_out_tasks_are_drawn_once_per_env_and_equal_a_fresh_draw(arm_env):
    cfg = PolicyEvalConfig(condition=1, split="seen", n_layouts=2, seed=777)
    first = held_out_tasks(arm_env, cfg)
    again = held_out_tasks(arm_env, cfg)
    assert len(again) == 2 and all(a is b for (a, _), (b, _) in zip(first, again))  # not drawn again
    for i, (layout, relation) in enumerate(first):
        fresh = E.held_out_task(arm_env, 1, "seen", i, 777)
        assert fresh.relation == relation
        for field in ("object_ids", "positions", "yaws"):
            np.testing.assert_array_equal(getattr(fresh.layout, field), getattr(layout, field))
    other = held_out_tasks(arm_env, PolicyEvalConfig(condition=1, split="unseen", n_layouts=2, seed=777))
    assert not any(a is b for (a, _), (b, _) in zip(first, other))
