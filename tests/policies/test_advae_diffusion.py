"""The advae_diffusion LeRobot policy (Diffusion Policy with the relation pathway): registration, training steps,
save/load, rollouts; and acting in the selected object's frame (action_space="object_ee") for both families."""

import numpy as np
import pytest
import torch

from advae_hub.models import ADVAE
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.advae_diffusion import ADVAEDiffusionConfig
from advae_hub.policies.evaluation import PolicyEvalConfig, evaluate_policy
from advae_hub.policies.training import load_policy, train_policy

pytestmark = pytest.mark.slow  # trains policies on a recorded demo set

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}
SMALL_DP = dict(down_dims=(16, 32), diffusion_step_embed_dim=16, horizon=8, n_action_steps=4, drop_n_last_frames=3)


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    torch.manual_seed(0)
    return ADVAE(**NARROW).eval().save_pretrained(tmp_path_factory.mktemp("enc") / "advae")


@pytest.fixture(scope="module")
def diffusion(pick_mini, encoder_dir, tmp_path_factory):
    cfg = ADVAEDiffusionConfig(encoder=str(encoder_dir), **SMALL_DP)
    return train_policy(pick_mini, cfg, tmp_path_factory.mktemp("dp") / "dp", steps=3, batch_size=4, progress=False)


def _window(pick_mini, i=1):
    """One observation window of two frames (episode frames i - 1 and i), batched, as training sees it."""
    items = [pick_mini.lerobot[j] for j in (i - 1, i)]
    keys = ("observation.images.front", "observation.state", "observation.boxes", "observation.target_index")
    return {k: torch.stack([it[k] for it in items])[None] for k in keys} | {"task": [items[-1]["task"]]}


def test_diffusion_plugin_registers_and_trains_with_both_losses(diffusion):
    import json

    import lerobot_policy_advae_diffusion  # noqa: F401  (the plugin distribution LeRobot's CLIs import)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    assert "advae_diffusion" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("advae_diffusion").__name__ == "ADVAEDiffusionPolicy"
    history = json.loads((diffusion / "train_history.json").read_text())["history"]
    assert len(history) == 3 and all({"diffusion_loss", "selection_loss"} <= set(h) for h in history)
    assert all(np.isfinite(h["loss"]) for h in history)


def test_the_optimiser_trains_the_selection_head_and_not_the_frozen_encoder(diffusion):
    policy, _, _ = load_policy(diffusion)
    trained = {id(p) for p in policy.get_optim_params()}
    assert {id(p) for p in policy.selection_head.parameters()} <= trained
    assert {id(p) for p in policy.diffusion.parameters()} <= trained
    assert not trained & {id(p) for p in policy.pair_encoder.parameters()}


def test_diffusion_save_load_gives_the_same_actions_and_no_image_stream(diffusion, pick_mini):
    policy, pre, _ = load_policy(diffusion)
    again, _, _ = load_policy(diffusion)
    assert not any(k.startswith("diffusion.rgb_encoder") for k in policy.state_dict())  # the image feeds the pathway
    assert policy.config.env_state_feature.shape == (4 * 13,)
    batch = pre(_window(pick_mini))
    noise = torch.randn(1, policy.config.horizon, 8, generator=torch.Generator().manual_seed(0))
    a = policy.predict_action_chunk(dict(batch), noise=noise.clone())
    b = again.predict_action_chunk(dict(batch), noise=noise.clone())
    assert a.shape == (1, policy.config.n_action_steps, 8) and torch.equal(a, b)
    assert 1 <= int(policy.last_selection[0]) <= 4


def test_diffusion_policy_rolls_out_in_the_arm_scene(diffusion, arm_env, tmp_path):
    cfg = PolicyEvalConfig(condition=1, split="unseen", n_layouts=2, max_steps=5, n_videos=0)
    rep = evaluate_policy(diffusion, cfg, env=arm_env, progress=False, output_dir=tmp_path)
    assert rep["n_rollouts"] == 2 and all(1 <= x["selected"] <= 4 for x in rep["rollouts"])


@pytest.mark.parametrize("family", ["act", "diffusion"])
def test_object_frame_policies_learn_and_act_in_the_selected_objects_frame(family, pick_mini, arm_env, tmp_path):
    from advae_hub.sim.layout import sample_layout, scene_rng

    if family == "act":
        cfg = ADVAEACTConfig(
            encoder=None, pair_features="box_displacement", action_space="object_ee", dim_model=32, n_heads=2
        )
    else:
        cfg = ADVAEDiffusionConfig(encoder=None, pair_features="box_displacement", action_space="object_ee", **SMALL_DP)
    policy, pre, post = load_policy(
        train_policy(pick_mini, cfg, tmp_path / family, steps=2, batch_size=4, progress=False)
    )
    assert policy.config.normalization_mapping["ACTION"].value == "IDENTITY"
    assert policy.config.object_frame is not None  # the chain and camera travel with the saved policy
    layout = sample_layout(arm_env.cfg.scene, scene_rng(999, 0))
    from advae_hub.policies.evaluation import rollout

    r = rollout(policy, pre, post, arm_env, layout, "top", max_steps=3)  # 5-number actions, through IK
    assert len(r.frames) == 4
    # Training targets: the demonstrated end-effector targets relative to the target object's place. The same
    # joint targets with the target's box 8 px to the right give targets shifted by exactly the place's shift.
    target = int(pick_mini.lerobot[1]["observation.target_index"])
    frame = pre(_window(pick_mini) if family == "diffusion" else _act_frame(pick_mini))
    shifted = dict(frame)
    shifted["observation.boxes"] = frame["observation.boxes"].clone()
    shifted["observation.boxes"][..., 4 * target : 4 * target + 4] += torch.tensor([8.0, 0.0, 8.0, 0.0])
    relations = policy._relations if family == "act" else (lambda b: policy._window_relations(b)[:2])
    joints = (torch.zeros(1, 3, 8) + torch.as_tensor(arm_env.cfg.home_qpos[:8])).float()
    targets, anchors = [], []
    policy.train()
    for f in (frame, shifted):
        relations(dict(f))
        anchors.append(policy.anchor.clone())
        targets.append(policy._object_actions({"action": joints, "action_is_pad": torch.zeros(1, 3, dtype=bool)}))
    policy.eval()
    shift = anchors[1] - anchors[0]
    assert shift.norm() > 0.01  # 8 px on the table, seen from the camera: a few centimetres
    torch.testing.assert_close(
        targets[1]["action"][..., :2] - targets[0]["action"][..., :2], (-shift / 0.1).expand(3, 2)[None]
    )
    torch.testing.assert_close(targets[1]["action"][..., 2:], targets[0]["action"][..., 2:])
    if family == "act":  # at inference the predictions are placed about the selected object's place
        from lerobot.policies.act.modeling_act import ACTPolicy

        policy.reset()
        for f in (frame, shifted):
            world = policy.predict_action_chunk(dict(f))
            anchor = policy.anchor.clone()  # the place of the object the head picked
            raw = ACTPolicy.predict_action_chunk(policy, policy._relations(dict(f))[0])
            torch.testing.assert_close(world, policy.object_frame.to_world(raw.double(), anchor.double()).float())


def _act_frame(pick_mini, i=2):
    item = pick_mini.lerobot[i]
    keys = ("observation.images.front", "observation.state", "observation.boxes", "observation.target_index")
    return {k: item[k][None] for k in keys} | {"task": [item["task"]]}
