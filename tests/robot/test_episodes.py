"""The Panda scene, the scripted experts and the LeRobot episode datasets they record."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from advae_hub.robot import episodes as E
from advae_hub.robot.assets import RobotAssetsMissing, panda_urdf
from advae_hub.sim.layout import RELATIONS, compute_relations


def test_missing_panda_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.setenv("ADVAE_PANDA_DIR", str(tmp_path))
    with pytest.raises(RobotAssetsMissing, match="advae-hub fetch-robot"):
        panda_urdf()


def test_expert_lifts_exactly_the_instructed_object(pick_mini):
    # A check of the scripted solution on its own demos: the lifted object is the one the task names.
    assert pick_mini.manifest["expert_success_rate"] >= 0.75
    ds = pick_mini.lerobot
    assert ds.num_episodes == 8 and ds.fps == 10
    recipe = pick_mini.recipe
    for ep in range(ds.num_episodes):
        first = ds[int(ds.meta.episodes["dataset_from_index"][ep])]
        relation = RELATIONS[ep % len(RELATIONS)]
        assert first["task"] == E.task_string(relation)
        from advae_hub.sim.layout import sample_layout, scene_rng

        layout = sample_layout(recipe.env.scene, scene_rng(recipe.seed, ep))
        assert int(first["observation.target_index"]) == int(
            compute_relations(recipe.env.scene, layout).target[RELATIONS.index(relation)]
        )
        assert torch.equal(first["objects.catalog_id"], torch.as_tensor(layout.object_ids))


def test_pick_success_rule_needs_the_instructed_object_alone():
    from advae_hub.robot.expert import picked_only

    assert picked_only(np.array([2]), 2)
    assert not picked_only([2, 3], 2)  # a second object came up with it
    assert not picked_only([], 2) and not picked_only([1], 2)
    assert not picked_only([], -1)  # undirected episodes have no target


def test_frames_carry_state_action_and_boxes(pick_mini):
    it = pick_mini.lerobot[3]
    assert it["observation.images.front"].shape == (3, 128, 128)
    assert it["observation.state"].shape == (9,) and it["action"].shape == (8,)
    boxes = it["observation.boxes"].view(5, 4)
    assert ((boxes[:, 2] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 1])).all()


@pytest.mark.slow  # records an undirected set
def test_relation_crops_from_both_kinds_of_episode(pick_mini, arm_env, tmp_path):
    o, p = pick_mini.relation_crops([0, 1])
    assert o.shape == (2, 5, 3, 64, 64) and p.shape == (2, 4, 3, 64, 64)
    assert float(p.min()) >= 0 and float(p.max()) <= 1 and float(p.std()) > 0.05
    wander = dataclasses.replace(
        E.get_episode_recipe("advae-hub/tabletop-undirected"), name="advae-hub/test-wander", n_episodes=1, chunk_size=1
    )
    path = E.record_episodes(wander, root=tmp_path / "wander", progress=False, env=arm_env)
    ep = E.InteractionEpisodes(wander, path, json.loads((path / E.MANIFEST).read_text()))
    ds = ep.lerobot
    assert int(ds[0]["observation.target_index"]) == -1 and ds[0]["task"] == E.UNDIRECTED_TASK
    poses = torch.stack([ds[i]["objects.pose"].view(5, 7)[:, :2] for i in (0, ds.num_frames - 1)])
    assert (poses[1] - poses[0]).norm(dim=1).max() > 0.01  # the arm moved something
    o, p = ep.relation_crops([0])
    assert p.shape == (1, 4, 3, 64, 64)


@pytest.mark.slow  # records two chunks twice
def test_interrupted_recording_resumes_without_redoing_chunks(arm_env, tmp_path, monkeypatch):
    recipe = dataclasses.replace(
        E.get_episode_recipe("advae-hub/tabletop-pick-mini"), name="advae-hub/test-resume", n_episodes=2, chunk_size=1
    )
    real = E.run_episode

    def crash_on_second(env, r, index):
        if index == 1:
            raise KeyboardInterrupt
        return real(env, r, index)

    monkeypatch.setattr(E, "run_episode", crash_on_second)
    root = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        E.record_episodes(recipe, root=root, progress=False, env=arm_env)
    assert not root.exists()  # never mistaken for a complete dataset
    assert (root.with_name("ds.build") / "shards" / "shard-000-of-001" / "chunk-00000").is_dir()
    calls = []
    monkeypatch.setattr(E, "run_episode", lambda env, r, i: calls.append(i) or real(env, r, i))
    E.record_episodes(recipe, root=root, progress=False, env=arm_env)
    assert calls == [1] and (root / E.MANIFEST).exists()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert LeRobotDataset(recipe.name, root=root, video_backend="pyav").num_episodes == 2


def test_bad_actions_and_recipes_fail_clearly(arm_env):
    with pytest.raises(ValueError, match="8 finite numbers"):
        arm_env.step(np.zeros(7))
    with pytest.raises(ValueError, match="kind must be"):
        dataclasses.replace(E.get_episode_recipe("advae-hub/tabletop-pick"), kind="push").validate()


def test_canonical_grasp_yaw_is_an_equivalent_grasp_near_home():
    from advae_hub.robot.expert import grasp_yaw
    from advae_hub.sim.catalog import paper_catalog

    cat = paper_catalog()
    prism, cube, cylinder = (cat.objects[cat.index(n)] for n in ("yellow_prism", "red_cube", "blue_cylinder"))
    for yaw in np.linspace(0, 2 * np.pi, 37):
        for spec, period in ((prism, np.pi), (cube, np.pi / 2)):
            raw, canon = grasp_yaw(spec, yaw), grasp_yaw(spec, yaw, canonical=True)
            assert -period / 2 - 1e-9 <= canon < period / 2 + 1e-9
            turns = (raw - canon) / period
            assert abs(turns - round(turns)) < 1e-9  # the same grasp, by the object's symmetry
        assert grasp_yaw(cylinder, yaw, canonical=True) == 0.0


def test_recipe_versions_and_condition_demos():
    v10, v11 = E.get_episode_recipe("advae-hub/tabletop-pick", "v1.0"), E.get_episode_recipe("advae-hub/tabletop-pick")
    assert v11.version == "v1.1" and v11.expert.canonical_yaw and not v10.expert.canonical_yaw
    # v1.1 and v1.2 fingerprints predate grasp_height: it stays out of them (their recorded datasets still load)
    for v in ("v1.1", "v1.2"):
        assert (
            "grasp_height"
            not in json.loads(E.get_episode_recipe("advae-hub/tabletop-pick-c1", v).fingerprint())["expert"]
        )
    assert (
        json.loads(E.get_episode_recipe("advae-hub/tabletop-pick-c1", "v1.3").fingerprint())["expert"]["grasp_height"]
        == 0.006
    )
    # Fields added after v1.0 stay out of its fingerprint, so datasets recorded by earlier releases still load.
    assert {"target_objects", "expert"}.isdisjoint(json.loads(v10.fingerprint()))
    assert "expert" in json.loads(v11.fingerprint())
    c1 = E.get_episode_recipe("advae-hub/tabletop-pick-c1")
    assert c1.target_objects == ("blue_cylinder", "pink_half_sphere")
    with pytest.raises(KeyError, match="no object"):
        dataclasses.replace(c1, target_objects=("purple_cone",)).validate()


def test_condition_demo_targets_are_training_objects(arm_env):
    recipe = E.get_episode_recipe("advae-hub/tabletop-pick-c2")
    names = set()
    for i in range(4):
        layout, target, actions = E.sample_pick_task(
            arm_env, recipe.seed, i, RELATIONS[i % 4], recipe.target_ids(), expert=recipe.expert
        )
        names.add(recipe.env.scene.catalog.objects[int(layout.object_ids[target])].name)
        assert len(actions) == 36
    assert names <= {"red_cube", "blue_cylinder"}


def test_missing_episode_files_name_the_file_and_the_record_command(pick_mini, tmp_path):
    import shutil

    from advae_hub.data.writer import DatasetIntegrityError
    from advae_hub.robot.episodes import load_episodes

    name = "advae-hub/tabletop-pick-mini"
    for rel, match in (
        ("videos/observation.images.front/chunk-000/file-000.mp4", r"is missing \(it holds episodes \[0, 1"),
        ("meta/episodes/chunk-000/file-000.parquet", r"is missing: info.json counts 8 episodes"),
        ("data/chunk-000/file-000.parquet", r"is missing \(it holds episodes"),
    ):
        root = tmp_path / rel.split("/")[0]
        shutil.copytree(pick_mini.root, root)
        (root / rel).unlink()
        fix = rf"; delete {root} and run `advae-hub record {name} --version v1.1 --root {root}`"
        with pytest.raises(DatasetIntegrityError, match=rf"{root}: {rel} {match}.*{fix}"):
            load_episodes(name, root=root, progress=False)


@pytest.mark.slow
def test_an_encoder_adapts_to_the_arms_frames_without_labels(pick_mini, tmp_path):
    from advae_hub import ADVAE
    from advae_hub.data.crops import CropConfig
    from advae_hub.errors import ConfigError
    from advae_hub.train.trainer import TrainConfig, train

    frames = pick_mini.visible_frames()
    boxes = np.asarray(pick_mini.lerobot.hf_dataset.with_format("numpy")["observation.boxes"])
    assert len(frames) and (boxes[frames] >= 0).all()
    pairs = pick_mini.pairs(CropConfig(size=32), scenes=frames[:6], progress=False)
    assert len(pairs) == 6 * 4
    o_i, o_j, p_ij = pairs.batch([0, 5])  # frame 0's pair with object 1, frame 1's with object 2
    o, p = pick_mini.relation_crops(frames[:2], CropConfig(size=32))
    assert torch.allclose(p_ij, torch.stack([p[0, 0], p[1, 1]]), atol=1 / 255) and torch.allclose(
        o_j[1], o[1, 2], atol=1 / 255
    )

    torch.manual_seed(0)
    base = ADVAE(hidden_dims=(8, 16, 16, 32, 32), latent_dim=16, image_size=32).save_pretrained(tmp_path / "base")
    cfg = TrainConfig(
        model="advae",
        init_from=str(base),
        episodes=pick_mini.recipe.name,
        dataset_root=str(pick_mini.root),
        batch_size=8,
        max_steps=3,
        output_dir=str(tmp_path / "adapted"),
        progress=False,
    )
    with pytest.raises(ConfigError, match="load_episodes"):
        train(cfg)  # the episodes come from the caller: the robot layer sits above the trainer
    adapted = ADVAE.from_pretrained(train(cfg, dataset=pick_mini))
    assert (adapted.config.dataset, adapted.config.dataset_version) == (pick_mini.recipe.name, pick_mini.recipe.version)
    before = ADVAE.from_pretrained(base)
    assert not torch.equal(adapted.pair_encoder.fc_mu.weight, before.pair_encoder.fc_mu.weight)


@pytest.mark.slow  # two grasps simulated to the lift
def test_low_grasp_holds_the_dome_that_slips_out_of_a_grasp_at_its_centre(arm_env):
    # v1.3's expert closes 6 mm above the table (PickConfig.grasp_height); v1.2's at the object centre, where the
    # half-sphere's dome slips out of the fingers on these two layouts (layout seed 9000, apart from every demo set).
    from advae_hub.robot.expert import lifted_objects, picked_only

    dome = np.array([arm_env.cfg.scene.catalog.index("pink_half_sphere")])
    lifted, close_z = {}, {}
    for version in ("v1.2", "v1.3"):
        expert = E.get_episode_recipe("advae-hub/tabletop-pick-c1", version).expert
        for i in (7, 13):
            layout, target, actions = E.sample_pick_task(arm_env, 9000, i, "left", dome, expert=expert)
            z0 = arm_env.observe().object_poses[:, 2].copy()
            for a in actions:
                if a[7] == 0 and (version, i) not in close_z:  # the tool's height as the fingers start to close
                    close_z[version, i] = float(arm_env.observe().tcp[2])
                arm_env.step(a)
            lifted[version, i] = picked_only(lifted_objects(arm_env, z0), target)
    assert E.get_episode_recipe("advae-hub/tabletop-pick-c1", "v1.3").expert.grasp_height == 0.006
    assert lifted["v1.3", 7] and lifted["v1.3", 13]
    assert not (lifted["v1.2", 7] and lifted["v1.2", 13])
    assert all(close_z["v1.2", i] - close_z["v1.3", i] > 0.005 for i in (7, 13))


def test_a_recorded_set_carries_its_dataset_card(pick_mini):
    from huggingface_hub import DatasetCard

    from advae_hub.robot.card import episode_card

    card = DatasetCard.load(pick_mini.root / "README.md")  # the Hub's own parser reads its front matter
    assert "LeRobot" in card.data.tags and card.data.task_categories == ["robotics"]
    rate = pick_mini.manifest["expert_success_rate"]
    assert f"| expert success | {100 * rate:.1f} % of the episodes |" in card.text
    assert f"| episodes | {pick_mini.recipe.n_episodes} " in card.text and "observation.target_index" in card.text
    assert (pick_mini.root / "README.md").read_text() == episode_card(pick_mini.recipe, rate)
    wander = E.get_episode_recipe("advae-hub/tabletop-undirected")
    assert "expert success | not applicable" in episode_card(wander) and E.UNDIRECTED_TASK in episode_card(wander)


def test_the_holding_expert_keeps_the_object_up_as_long_as_a_study_rollout(arm_env):
    # shapes v1.1: v1.0's expert, then 14 steps holding the lifted object, so the demos last as long as the study's
    # rollouts and show what to do once the object is up (without, the policy drifted and let go after step 36)
    from advae_hub.robot.expert import lifted_objects
    from advae_hub.studies.policy_study import PolicyStudyConfig

    v10, v11 = (E.get_episode_recipe("advae-hub/tabletop-pick-c1-shapes", v) for v in ("v1.0", "v1.1"))
    assert (v10.seed, v10.n_episodes, v10.excluded_shapes) == (v11.seed, v11.n_episodes, v11.excluded_shapes)
    assert v11.expert == dataclasses.replace(v10.expert, hold_steps=14)
    assert "hold_steps" not in json.loads(v10.fingerprint())["expert"]  # the recorded v1.0 sets still load
    expert = E.get_episode_recipe("advae-hub/tabletop-pick-c1", "v1.3").expert
    layout, target, short = E.sample_pick_task(arm_env, 9000, 3, "left", None, expert=expert)
    _, _, held = E.sample_pick_task(arm_env, 9000, 3, "left", None, expert=v11.expert)
    assert len(short) == 36 and len(held) == 50 == PolicyStudyConfig().max_steps
    np.testing.assert_array_equal(np.stack(held[:36]), np.stack(short))
    np.testing.assert_array_equal(np.stack(held[36:]), np.stack([short[-1]] * 14))  # still, the gripper closed
    arm_env.reset(layout)
    z0 = arm_env.observe().object_poses[:, 2].copy()
    for a in held:
        arm_env.step(a)
    assert list(lifted_objects(arm_env, z0)) == [target]
