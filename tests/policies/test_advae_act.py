"""The advae_act LeRobot policy: plugin registration, CPU training steps, save/load, a short rollout."""

import pytest
import torch

from advae_hub.models import ADVAE
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.advae_act.modeling_advae_act import relation_of_task
from advae_hub.policies.training import evaluate_policy, load_policy, rollout, train_policy
from advae_hub.sim.layout import sample_layout, scene_rng

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    torch.manual_seed(0)
    return ADVAE(**NARROW).eval().save_pretrained(tmp_path_factory.mktemp("enc") / "advae")


@pytest.fixture(scope="module")
def trained(pick_mini, encoder_dir, tmp_path_factory):
    cfg = ADVAEACTConfig(encoder=str(encoder_dir), dim_model=32, dim_feedforward=64, n_heads=2, vision_backbone="resnet18")
    return train_policy(pick_mini, cfg, tmp_path_factory.mktemp("pol") / "advae_act", steps=3, batch_size=4, progress=False)


def test_plugin_registers_with_lerobot():
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    assert "advae_act" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("advae_act").__name__ == "ADVAEACTPolicy"


def test_training_steps_log_act_and_selection_losses(trained):
    import json

    hist = json.loads((trained / "train_history.json").read_text())["history"]
    assert len(hist) == 3
    assert all(torch.isfinite(torch.tensor(h["loss"])) for h in hist)
    assert {"l1_loss", "selection_loss", "selection_accuracy"} <= set(hist[0])


def test_save_load_round_trip_gives_the_same_actions(trained, pick_mini):
    policy, pre, post = load_policy(trained)
    again, pre2, _ = load_policy(trained)
    item = pick_mini.lerobot[0]
    batch = {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")} | {"task": item["task"]}
    a = policy.predict_action_chunk(pre(dict(batch)))
    b = again.predict_action_chunk(pre2(dict(batch)))
    assert torch.equal(a, b)
    for k, v in policy.state_dict().items():
        assert torch.equal(v, again.state_dict()[k])
    assert policy.config.encoder is None and policy.config.encoder_arch["latent_dim"] == 16
    sel = policy.select_object(pre(dict(batch)))
    assert 1 <= int(sel) <= 4


def test_short_rollout_and_eval(trained, arm_env, tmp_path):
    policy, pre, post = load_policy(trained)
    ok, frames = rollout(policy, pre, post, arm_env, sample_layout(arm_env.cfg.scene, scene_rng(999, 0)), "top", max_steps=4)
    assert isinstance(ok, bool) and len(frames) == 5 and frames[0].shape == (128, 128, 3)
    r = evaluate_policy(trained, n_layouts=1, max_steps=3, env=arm_env, progress=False, frames_dir=tmp_path)
    assert 0.0 <= r["success_rate"] <= 1.0 and (tmp_path / "advae_act_rollouts.png").exists()
    assert r["head_selection_accuracy"] in (0.0, 1.0)  # one layout: the head picked the target or not


def test_pixels_only_baseline_trains(pick_mini, tmp_path):
    cfg = ADVAEACTConfig(use_relation_embeddings=False, dim_model=32, dim_feedforward=64, n_heads=2)
    out = train_policy(pick_mini, cfg, tmp_path / "pixels", steps=2, batch_size=4, progress=False)
    policy, _, _ = load_policy(out)
    assert not hasattr(policy, "selection_head")
    assert evaluate_policy(out, n_layouts=1, max_steps=2, progress=False)["head_selection_accuracy"] is None


def test_instruction_must_name_one_relation():
    assert relation_of_task("pick up the object to the top of the green cube") == 2
    with pytest.raises(ValueError, match="exactly one"):
        relation_of_task("pick up the red cube")
