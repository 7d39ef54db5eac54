import dataclasses

import numpy as np
import pytest

from advae_hub.robot import episodes as E
from advae_hub.robot.env import EE_DIM
from advae_hub.robot.expert import grasp_yaw, lifted_objects, picked_only


def _task(env, index=0, relation="left"):
    return E.sample_pick_task(env, 5, index, relation, expert=E.LOW_GRASP_EXPERT)


def test_tool_targets_are_the_experts_waypoints_and_invert_through_ik(arm_env):
    layout, target, actions = _task(arm_env)
    c = E.LOW_GRASP_EXPERT
    grasp = actions[c.move_steps + c.descend_steps - 1]  # the end of the descent: the grasp waypoint
    ee = arm_env.tool_target(grasp)
    spec = arm_env.cfg.scene.catalog.objects[int(layout.object_ids[target])]
    np.testing.assert_allclose(ee[:3], [*layout.positions[target][:2], c.grasp_height], atol=1e-3)
    yaw = grasp_yaw(spec, float(layout.yaws[target]), canonical=True)
    assert abs(np.angle(np.exp(1j * (ee[3] - yaw)))) < 1e-2 and ee[4] == pytest.approx(grasp[-1])
    for a in actions[::5]:
        e = arm_env.tool_target(a)
        back = arm_env.tool_target(arm_env.joint_action(e))
        np.testing.assert_allclose(back[:3], e[:3], atol=5e-4)
        assert abs(np.angle(np.exp(1j * (back[3] - e[3])))) < 1e-2
    with pytest.raises(ValueError, match="end-effector action"):
        arm_env.joint_action(np.zeros(EE_DIM + 1))


@pytest.mark.slow
def test_the_experts_plan_replayed_as_end_effector_actions_picks_the_object(arm_env):
    layout, target, actions = _task(arm_env, index=1, relation="right")
    ees = [arm_env.tool_target(a) for a in actions]
    z0 = arm_env.observe().object_poses[:, 2].copy()
    for e in ees:
        arm_env.step_ee(e)
    assert picked_only(lifted_objects(arm_env, z0), target)


def test_shape_diverse_recipes_are_registered_and_keep_unseen_objects_out():
    for condition, left_out in ((1, ("box",)), (2, ("box", "half_sphere", "sphere"))):
        r = E.get_episode_recipe(f"advae-hub/tabletop-pick-c{condition}-shapes")
        cond = E.PAPER_CONDITIONS[condition]
        assert r.excluded_shapes == left_out and r.ee_actions and r.env.scene.n_objects == 5
        assert not set(r.target_objects) & set(cond.test_objects)
        cat = r.env.scene.catalog
        shapes = {cat.objects[cat.index(n)].shape for n in r.target_objects if n not in cond.train_objects}
        assert shapes and not shapes & set(left_out)  # the family's targets
        assert "action.ee" in E.features(r)
    old = E.get_episode_recipe("advae-hub/tabletop-pick-c1", "v1.3")
    assert "ee_actions" not in old.fingerprint() and "action.ee" not in E.features(old)  # old sets unchanged


@pytest.mark.slow
def test_a_shape_diverse_recording_stores_end_effector_actions_and_its_card(tmp_path):
    from advae_hub.robot.env import TabletopArmEnv

    recipe = dataclasses.replace(E.get_episode_recipe("advae-hub/tabletop-pick-c2-shapes"), n_episodes=2, chunk_size=2)
    env = TabletopArmEnv(recipe.env)
    path = E.record_episodes(recipe, root=tmp_path / "ep", progress=False, env=env)
    eps = E.InteractionEpisodes(recipe, path, {})
    cols = eps.lerobot.hf_dataset.with_format("numpy")[:]
    ee, act = np.asarray(cols["action.ee"]), np.asarray(cols["action"])
    assert ee.shape == (len(act), EE_DIM)
    for k in range(0, len(act), 7):
        np.testing.assert_allclose(ee[k], env.tool_target(act[k]), atol=1e-5)
    card = (path / "README.md").read_text()
    assert "box, half_sphere, sphere (the shapes of the condition's unseen objects" in card
