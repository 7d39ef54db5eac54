"""The advae_act LeRobot policy: plugin registration, CPU training steps, save/load, a short rollout."""

import json

import numpy as np
import pytest
import torch

from advae_hub.models import ADVAE
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.advae_act.modeling_advae_act import relation_of_task
from advae_hub.policies.evaluation import PolicyEvalConfig, evaluate_policy, held_out_tasks, observation_batch, rollout
from advae_hub.policies.training import FrameCache, frames_key, load_policy, train_policy
from advae_hub.robot.episodes import task_string
from advae_hub.sim.layout import sample_layout, scene_rng

from ..utils.chunked_worker import fill_up, small_tmpfs

# training and rolling out policies (a recorded demo set, ACT steps): the slow tier
pytestmark = pytest.mark.slow

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    torch.manual_seed(0)
    return ADVAE(**NARROW).eval().save_pretrained(tmp_path_factory.mktemp("enc") / "advae")


@pytest.fixture(scope="module")
def trained(pick_mini, encoder_dir, tmp_path_factory):
    cfg = ADVAEACTConfig(encoder=str(encoder_dir), act_sees_images=True, dim_model=32, dim_feedforward=64, n_heads=2)
    return train_policy(
        pick_mini, cfg, tmp_path_factory.mktemp("pol") / "advae_act", steps=3, batch_size=4, progress=False
    )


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


def test_train_policy_writes_a_model_card(trained, pick_mini, encoder_dir):
    from huggingface_hub import ModelCard

    card = ModelCard.load(trained / "README.md")
    assert card.data.library_name == "lerobot" and card.data.datasets == [pick_mini.recipe.name]
    demos = len(pick_mini.successful_episodes())
    assert (
        f"`{encoder_dir}`" in card.text
        and f"`{pick_mini.recipe.name}@{pick_mini.recipe.version}`, {demos} demonstrations" in card.text
    )
    assert "| training steps | 3 |" in card.text and "| batch size | 4 |" in card.text
    assert "lerobot-eval --env.type=advae_tabletop" in card.text


def test_save_load_round_trip_gives_the_same_actions(trained, pick_mini):
    policy, pre, post = load_policy(trained)
    again, pre2, _ = load_policy(trained)
    item = pick_mini.lerobot[0]
    batch = {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")} | {
        "task": item["task"]
    }
    a = policy.predict_action_chunk(pre(dict(batch)))
    b = again.predict_action_chunk(pre2(dict(batch)))
    assert torch.equal(a, b)
    for k, v in policy.state_dict().items():
        assert torch.equal(v, again.state_dict()[k])
    assert policy.config.encoder is None and policy.config.encoder_arch["latent_dim"] == 16
    sel = policy.select_object(pre(dict(batch)))
    assert 1 <= int(sel) <= 4


def test_short_rollout_and_eval(trained, arm_env, tmp_path):
    import av

    policy, pre, post = load_policy(trained)
    layout = sample_layout(arm_env.cfg.scene, scene_rng(999, 0))
    r = rollout(policy, pre, post, arm_env, layout, "top", max_steps=4)
    assert isinstance(r.success, bool) and len(r.frames) == 5 and r.frames[0].shape == (128, 128, 3)
    assert 1 <= r.selected <= 4 and 1 <= r.target <= 4
    # The head's pick recorded from the acting pass is the one a separate selection pass gives.
    first = observation_batch(arm_env.reset(layout), task_string("top"))
    assert r.selected == int(policy.select_object(pre(first)))
    cfg = PolicyEvalConfig(condition=1, split="unseen", n_layouts=2, max_steps=3, n_videos=1)
    rep = evaluate_policy(trained, cfg, env=arm_env, progress=False, output_dir=tmp_path)
    rolls = rep["rollouts"]
    assert rep["n_rollouts"] == 2 and rep["success_rate"] == np.mean([x["success"] for x in rolls])
    assert rep["head_selection_accuracy"] == np.mean([x["selected"] == x["target"] for x in rolls])
    # Two layouts cycle through the relations: one rollout each for "left" and "right", in the per-relation split.
    assert [x["relation"] for x in rep["rollouts"]] == ["left", "right"]
    assert {k: v["n_rollouts"] for k, v in rep["per_relation"].items()} == {"left": 1, "right": 1}
    for x in rep["rollouts"]:
        assert rep["per_relation"][x["relation"]]["success_rate"] == float(x["success"])
        assert len(x["objects"]) == 5 and x["objects"][0] == "green_cube"
    assert (tmp_path / "advae_act_c1_unseen_rollouts.png").exists()
    with av.open(str(tmp_path / "advae_act_c1_unseen_0.mp4")) as video:  # a real, decodable video of the rollout
        frames = [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]
    assert len(frames) == 4 and frames[0].shape == (128, 128, 3)
    saved = json.loads((tmp_path / "advae_act_c1_unseen.json").read_text())
    assert [x["target"] for x in saved["rollouts"]] == [x["target"] for x in rep["rollouts"]]


def test_held_out_tasks_follow_the_condition_split(arm_env):
    from advae_hub.data.splits import PAPER_CONDITIONS
    from advae_hub.sim.layout import RELATIONS, compute_relations

    cat = arm_env.cfg.scene.catalog
    for split, names in (("seen", PAPER_CONDITIONS[2].train_objects), ("unseen", PAPER_CONDITIONS[2].test_objects)):
        tasks = held_out_tasks(arm_env, PolicyEvalConfig(condition=2, split=split, n_layouts=4))
        targets = [int(compute_relations(arm_env.cfg.scene, lay).target[RELATIONS.index(rel)]) for lay, rel in tasks]
        assert {cat.objects[int(lay.object_ids[t])].name for (lay, _), t in zip(tasks, targets)} <= set(names)
        assert [rel for _, rel in tasks] == list(RELATIONS)
    with pytest.raises(ValueError, match="split must be"):
        PolicyEvalConfig(split="novel").validate()


def test_pixels_only_baseline_is_told_the_relation(pick_mini, tmp_path):
    cfg = ADVAEACTConfig(object_selection="none", dim_model=32, dim_feedforward=64, n_heads=2)
    out = train_policy(pick_mini, cfg, tmp_path / "pixels", steps=2, batch_size=4, progress=False)
    policy, pre, _ = load_policy(out)
    assert not hasattr(policy, "selection_head") and policy.config.env_state_feature.shape == (4,)
    item = pick_mini.lerobot[0]
    batch = pre(
        {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")}
        | {"task": item["task"]}
    )
    a = policy.predict_action_chunk(batch)
    other = task_string("right" if "left" in item["task"] else "left")
    b = policy.predict_action_chunk(batch | {"task": [other]})
    assert not torch.equal(a, b)  # the instruction reaches the action model
    with pytest.raises(ValueError, match="no selection head"):
        policy.select_object(batch)


def test_relation_policy_without_act_images_has_no_resnet(pick_mini, encoder_dir, tmp_path):
    cfg = ADVAEACTConfig(
        encoder=str(encoder_dir), dim_model=32, dim_feedforward=64, n_heads=2
    )  # ACT without images: the default
    out = train_policy(pick_mini, cfg, tmp_path / "noimg", steps=2, batch_size=4, progress=False)
    policy, pre, _ = load_policy(out)
    assert not hasattr(policy.model, "backbone") and policy.config.image_key == "observation.images.front"
    item = pick_mini.lerobot[5]
    batch = pre(
        {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")}
        | {"task": item["task"]}
    )
    assert policy.predict_action_chunk(batch).shape == (1, cfg.chunk_size, 8)


def test_training_keeps_only_successful_demos_and_caches_exact_frames(pick_mini):
    ok = pick_mini.successful_episodes()
    flags = pick_mini.lerobot.hf_dataset.with_format("numpy")["episode.success"]
    eps = pick_mini.lerobot.hf_dataset.with_format("numpy")["episode_index"]
    assert ok == sorted({int(e) for e, f in zip(eps, flags) if int(f) == 1})
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(pick_mini.recipe.name, root=pick_mini.root, video_backend="pyav", episodes=ok[:1])
    cache = FrameCache(ds, progress=False)
    assert len(cache) == len(ds)
    for i in (0, len(ds) - 1):
        assert torch.equal(cache[i]["observation.images.front"], ds[i]["observation.images.front"])


def test_decoded_frames_are_stored_once_and_loaded_bit_for_bit(pick_mini, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    class CountingDataset(LeRobotDataset):
        reads = 0

        def __getitem__(self, i):
            CountingDataset.reads += 1
            return super().__getitem__(i)

    windows = {"observation.images.front": [-0.1, 0.0], "action": [0.0, 0.1, 0.2]}  # Diffusion-like windows
    ds = CountingDataset(
        pick_mini.recipe.name, root=pick_mini.root, video_backend="pyav", episodes=[0], delta_timestamps=windows
    )
    key = frames_key(pick_mini.root, [0], ds.delta_timestamps)
    assert key == frames_key(pick_mini.root, [0], windows) != frames_key(pick_mini.root, [0, 1], windows)
    store = tmp_path / "frames" / key
    (tmp_path / "frames" / f".{key}.tmp-1@host-x").mkdir(parents=True)  # a killed writer's leftover is no cache
    first = FrameCache(ds, progress=False, store=store)
    assert CountingDataset.reads == len(ds) and store.is_dir()
    CountingDataset.reads = 0
    again = FrameCache(ds, progress=False, store=store)
    assert CountingDataset.reads == 0  # loaded, not decoded
    assert len(again) == len(first)
    for i in range(len(first)):
        a, b = first[i], again[i]
        assert list(a) == list(b)
        for k, v in a.items():
            assert torch.equal(v, b[k]) and v.dtype == b[k].dtype if torch.is_tensor(v) else v == b[k], k
    with small_tmpfs(tmp_path / "full", "64k") as mnt:
        fill_up(mnt)
        with pytest.warns(UserWarning, match="disk is full"):
            on_full_disk = FrameCache(ds, progress=False, store=mnt / "frames" / key)
        assert len(on_full_disk) == len(ds) and not (mnt / "frames" / key).exists()  # no half-written store
        assert torch.equal(on_full_disk[3]["observation.images.front"], first[3]["observation.images.front"])


def test_instruction_must_name_one_relation():
    assert relation_of_task("pick up the object to the top of the green cube") == 2
    with pytest.raises(ValueError, match="exactly one"):
        relation_of_task("pick up the red cube")


def test_box_features_carry_centre_size_and_fourier_terms():
    from advae_hub.policies.advae_act.modeling_advae_act import box_features

    f = box_features(torch.tensor([[32.0, 64.0, 64.0, 96.0]]), 128.0, octaves=2)
    assert f.shape == (1, 4 * 5)
    assert torch.allclose(f[0, :4], torch.tensor([0.375, 0.625, 0.25, 0.25]))
    # sin(pi * 0.375) and sin(2 pi * 0.375) for the centre's x; cos terms follow the sin block
    assert torch.allclose(f[0, 4:6], torch.sin(torch.pi * torch.tensor([0.375, 0.75])), atol=1e-6)
    assert torch.allclose(f[0, 12:14], torch.cos(torch.pi * torch.tensor([0.375, 0.75])), atol=1e-6)
    assert box_features(torch.zeros(2, 3, 4), 128.0, octaves=0).shape == (2, 3, 4)


def test_finetuned_encoder_recipe_updates_the_encoder(pick_mini, encoder_dir, trained, tmp_path):
    cfg = ADVAEACTConfig(encoder=str(encoder_dir), freeze_encoder=False, dim_model=32, dim_feedforward=64, n_heads=2)
    out = train_policy(pick_mini, cfg, tmp_path / "ft", steps=2, batch_size=4, progress=False)
    policy, _, _ = load_policy(out)
    start = ADVAE.from_pretrained(encoder_dir).pair_encoder.state_dict()
    moved = [
        k for k, v in policy.pair_encoder.state_dict().items() if v.is_floating_point() and not torch.equal(v, start[k])
    ]
    assert moved  # fine-tuning moves the encoder's weights ...
    frozen, _, _ = load_policy(trained)
    for k, v in frozen.pair_encoder.state_dict().items():  # ... the frozen default keeps them
        assert torch.equal(v, start[k])


def test_an_object_hidden_by_the_arm_does_not_stop_the_policy(trained, pick_mini):
    policy, pre, _ = load_policy(trained)
    item = pick_mini.lerobot[0]
    batch = {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")} | {
        "task": item["task"]
    }
    boxes = batch["observation.boxes"].clone().view(-1, 4)
    boxes[2] = -1.0  # object 2 has no visible pixel in this frame: the empty-mask marker
    hidden = pre(dict(batch) | {"observation.boxes": boxes.reshape(-1)})
    a = policy.predict_action_chunk(hidden)
    assert a.shape == policy.predict_action_chunk(pre(dict(batch))).shape and torch.isfinite(a).all()
    assert 1 <= int(policy.select_object(hidden)) <= 4


def test_objects_the_arm_hides_are_masked_out_of_the_selection(trained, pick_mini):
    from advae_hub.policies.advae_act.modeling_advae_act import mask_hidden

    policy, pre, _ = load_policy(trained)
    item = pick_mini.lerobot[0]
    batch = {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")} | {
        "task": item["task"]
    }
    boxes = batch["observation.boxes"].clone().view(-1, 4)
    boxes[2] = -1.0
    with torch.no_grad():
        _, energies = policy._relations(pre(dict(batch) | {"observation.boxes": boxes.reshape(-1)}))
    assert energies[0, 1] == float("-inf") and torch.isfinite(energies[0, [0, 2, 3]]).all()  # object 2 = position 1
    assert energies.softmax(-1)[0, 1] == 0 and int(policy.last_selection[0]) != 2
    # a hidden reference hides every pair: nothing to choose among, the energies stay as they are
    e = torch.randn(2, 4)
    vis = torch.tensor([[False, True, True, True, True], [True, True, False, True, True]])
    out = mask_hidden(e, vis)
    assert torch.equal(out[0], e[0]) and out[1, 1] == float("-inf") and torch.equal(out[1, [0, 2, 3]], e[1, [0, 2, 3]])


def test_policy_cuts_crops_with_its_encoders_preprocessing(pick_mini, tmp_path):
    """The crop settings saved in the encoder's config.json (margin, letterbox) are the policy's, after a
    save/load round trip too; the pair encoder sees exactly those crops."""
    from advae_hub import CropConfig
    from advae_hub.data.crops import scene_crops

    crop = CropConfig(size=64, margin_px=6.0, keep_aspect=True)
    torch.manual_seed(0)
    enc = ADVAE(crop=crop, **NARROW).eval().save_pretrained(tmp_path / "enc")
    cfg = ADVAEACTConfig(encoder=str(enc), dim_model=32, dim_feedforward=64, n_heads=2)
    out = train_policy(pick_mini, cfg, tmp_path / "pol", steps=1, batch_size=2, progress=False)
    policy, pre, _ = load_policy(out)
    assert policy.crop == crop and policy.config.encoder_arch["crop"] == crop.to_dict()
    item = pick_mini.lerobot[0]
    batch = pre(
        {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")}
        | {"task": item["task"]}
    )
    seen = []
    handle = policy.pair_encoder.register_forward_pre_hook(lambda m, args: seen.append(args[0].detach().clone()))
    policy.select_object(batch)
    handle.remove()
    images = batch["observation.images.front"].float()
    boxes = batch["observation.boxes"].reshape(images.shape[0], -1, 4).float()
    want = scene_crops(images, boxes, crop, allow_hidden=True)[1].flatten(0, 1)
    assert torch.equal(seen[0], want)
    assert not torch.equal(seen[0], scene_crops(images, boxes, CropConfig(), allow_hidden=True)[1].flatten(0, 1))


def _frame(pick_mini, i=0):
    item = pick_mini.lerobot[i]
    keys = ("observation.images.front", "observation.state", "observation.boxes", "observation.target_index")
    return {k: item[k] for k in keys} | {"task": item["task"]}


SMALL_ACT = dict(dim_model=32, dim_feedforward=64, n_heads=2)


def test_oracle_selects_the_instructed_object_and_is_told_it_in_rollouts(pick_mini, encoder_dir, arm_env, tmp_path):
    cfg = ADVAEACTConfig(encoder=str(encoder_dir), object_selection="oracle", **SMALL_ACT)
    out = train_policy(pick_mini, cfg, tmp_path / "oracle", steps=2, batch_size=4, progress=False)
    policy, pre, post = load_policy(out)
    assert not hasattr(policy, "selection_head")
    frame = _frame(pick_mini, 3)
    assert int(policy.select_object(pre(dict(frame)))) == int(frame["observation.target_index"])
    with pytest.raises(ValueError, match="oracle"):
        policy.select_object(pre({k: v for k, v in frame.items() if k != "observation.target_index"}))
    layout = sample_layout(arm_env.cfg.scene, scene_rng(999, 1))
    r = rollout(policy, pre, post, arm_env, layout, "left", max_steps=2)
    assert r.selected == r.target  # the rollout gave it the instructed object


def test_displacement_row_scores_box_displacements_without_an_encoder(pick_mini, tmp_path):
    from advae_hub.policies.advae_act.modeling_advae_act import displacement_features

    cfg = ADVAEACTConfig(encoder=None, pair_features="box_displacement", act_reads_pair_features=True, **SMALL_ACT)
    out = train_policy(pick_mini, cfg, tmp_path / "disp", steps=2, batch_size=4, progress=False)
    policy, pre, _ = load_policy(out)
    assert not hasattr(policy, "pair_encoder") and hasattr(policy, "selection_head")
    assert policy.config.env_state_feature.shape == (2 * 13 + 4 * 13,)
    frame = pre(_frame(pick_mini, 2))
    base = policy.predict_action_chunk(dict(frame))
    moved = dict(frame)
    moved["observation.boxes"] = frame["observation.boxes"].clone()
    moved["observation.boxes"][..., 4:8] += 10.0  # object 1 shifted 10 px right: another displacement
    assert not torch.equal(policy.predict_action_chunk(moved), base)
    boxes = torch.tensor([[[10.0, 10, 20, 20], [40, 10, 50, 20], [10, 40, 20, 50]]])
    d = displacement_features(boxes, 100.0, 0)
    assert torch.allclose(d, torch.tensor([[[0.3, 0.0], [0.0, 0.3]]]))


def test_pixels_baseline_backbones(pick_mini, encoder_dir, tmp_path):
    from torchvision.ops.misc import FrozenBatchNorm2d

    from advae_hub.policies.advae_act.modeling_advae_act import EncoderFeatureMap

    bn = ADVAEACTConfig(object_selection="none", pixels_backbone="resnet18-bn", **SMALL_ACT)
    policy, _, _ = load_policy(train_policy(pick_mini, bn, tmp_path / "bn", steps=2, batch_size=4, progress=False))
    norms = [m for m in policy.model.backbone.modules() if isinstance(m, (FrozenBatchNorm2d, torch.nn.BatchNorm2d))]
    assert norms and all(type(m) is torch.nn.BatchNorm2d for m in norms)
    assert any(float(m.running_var.sub(1).abs().max()) > 0 for m in norms)  # trained: its statistics moved

    enc = ADVAEACTConfig(object_selection="none", pixels_backbone="encoder", encoder=str(encoder_dir), **SMALL_ACT)
    policy, pre, _ = load_policy(train_policy(pick_mini, enc, tmp_path / "enc", steps=2, batch_size=4, progress=False))
    assert isinstance(policy.model.backbone, EncoderFeatureMap)
    zoo = ADVAE.from_pretrained(encoder_dir).pair_encoder.features.state_dict()
    for k, v in policy.model.backbone.features.state_dict().items():  # frozen, batch-norm statistics included
        assert torch.equal(v, zoo[k]), k
    assert policy.predict_action_chunk(pre(_frame(pick_mini, 1))).shape == (1, enc.chunk_size, 8)


def test_selection_head_is_standardised_on_training_frames(trained, pick_mini):
    from torch.utils.data import default_collate

    policy, pre, _ = load_policy(trained)
    head = policy.selection_head
    d = policy.config.encoder_arch["latent_dim"]
    assert not torch.equal(head.std[:d], torch.ones(d)) and torch.equal(head.std[d:], torch.ones(4))
    # the saved statistics are those of every training frame's visible pairs (fewer than 1024 frames here)
    frames = [
        i
        for i, e in enumerate(pick_mini.lerobot.hf_dataset["episode_index"])
        if int(e) in pick_mini.successful_episodes()
    ]
    e, _, visible, _ = policy._pair_features(pre(default_collate([pick_mini.lerobot[i] for i in frames])))
    x = e[visible[:, :1] & visible[:, 1:]]
    assert torch.allclose(head.mean[:d], x.mean(0), atol=1e-5) and torch.allclose(head.std[:d], x.std(0), rtol=1e-4)
    batch = pre(default_collate([pick_mini.lerobot[i] for i in frames[::4]]))
    # a policy trained by another loop (lerobot-train) standardises on its first training batch
    head.mean.zero_(), head.std.fill_(1.0)
    policy.selection_calibrated = False
    policy.train()
    chunk = policy.config.chunk_size  # ACT's loss wants action chunks: the frame's action, repeated
    policy.forward(
        batch
        | {
            "action": batch["action"][:, None].expand(-1, chunk, -1),
            "action_is_pad": torch.zeros(len(frames[::4]), chunk, dtype=torch.bool),
        }
    )
    assert policy.selection_calibrated and not torch.equal(head.std[:d], torch.ones(d))


def test_teacher_forced_act_reads_the_demonstrated_target_in_training_and_the_heads_pick_at_inference(
    pick_mini, encoder_dir, tmp_path
):
    from lerobot.utils.constants import OBS_ENV_STATE
    from torch.utils.data import default_collate

    from advae_hub.policies.advae_act.modeling_advae_act import box_features

    cfg = ADVAEACTConfig(encoder=str(encoder_dir), act_input="target", act_reads_pair_features=True, **SMALL_ACT)
    policy, pre, _ = load_policy(
        train_policy(pick_mini, cfg, tmp_path / "target", steps=2, batch_size=4, progress=False)
    )
    batch = pre(default_collate([pick_mini.lerobot[i] for i in (3, 40, 80)]))
    e, boxes, _, size = policy._pair_features(batch)
    feats = torch.cat([e, box_features(boxes[:, 1:], size, policy.config.box_frequencies)], dim=-1)
    rows = torch.arange(3)
    policy.train()
    state, energies = policy._relations(batch)
    target = batch["observation.target_index"].reshape(-1) - 1
    assert torch.allclose(state[OBS_ENV_STATE], feats[rows, target])  # one object's features, not a mix
    policy.eval()
    state, energies = policy._relations(batch)
    assert torch.allclose(state[OBS_ENV_STATE], feats[rows, energies.argmax(-1)])


def test_a_relation_policy_evaluated_as_oracle_is_given_the_instructed_object(trained, arm_env, tmp_path):
    cfg = PolicyEvalConfig(condition=1, split="seen", n_layouts=2, max_steps=2, n_videos=0, object_selection="oracle")
    rep = evaluate_policy(trained, cfg, env=arm_env, progress=False, output_dir=tmp_path, name="oracle")
    assert rep["head_selection_accuracy"] == 1.0 and all(x["selected"] == x["target"] for x in rep["rollouts"])
    assert (tmp_path / "oracle_c1_seen.json").exists()
    with pytest.raises(ValueError, match="object_selection must be"):
        PolicyEvalConfig(object_selection="random")


def test_a_policy_saved_before_act_input_existed_keeps_its_soft_mix(trained, tmp_path):
    import shutil

    old = shutil.copytree(trained, tmp_path / "old")
    cfg = json.loads((old / "config.json").read_text())
    assert cfg.pop("act_input") == "target"
    (old / "config.json").write_text(json.dumps(cfg))
    assert load_policy(old)[0].config.act_input == "soft" and load_policy(trained)[0].config.act_input == "target"


def test_teacher_forced_policy_holds_the_oracles_act_bit_for_bit(pick_mini, encoder_dir, tmp_path):
    # what makes "the relation policy evaluated with object_selection=oracle" the oracle row: its ACT is the one an
    # oracle policy trains (the head learns beside it and never reaches ACT's weights)
    kw = dict(encoder=str(encoder_dir), **SMALL_ACT)
    rel = load_policy(
        train_policy(
            pick_mini, ADVAEACTConfig(act_input="target", **kw), tmp_path / "rel", steps=3, batch_size=4, progress=False
        )
    )[0].state_dict()
    oracle = load_policy(
        train_policy(
            pick_mini,
            ADVAEACTConfig(object_selection="oracle", **kw),
            tmp_path / "oracle",
            steps=3,
            batch_size=4,
            progress=False,
        )
    )[0].state_dict()
    assert set(rel) - set(oracle) == {k for k in rel if k.startswith("selection_head.")}
    assert all(torch.equal(v, rel[k]) for k, v in oracle.items())


def test_box_only_act_reads_the_selected_box_and_not_its_embedding(pick_mini, encoder_dir, tmp_path):
    from lerobot.utils.constants import OBS_ENV_STATE
    from torch.utils.data import default_collate

    from advae_hub.policies.advae_act.modeling_advae_act import box_features

    cfg = ADVAEACTConfig(encoder=str(encoder_dir), act_reads_pair_features=False, **SMALL_ACT)
    policy, pre, _ = load_policy(train_policy(pick_mini, cfg, tmp_path / "box", steps=2, batch_size=4, progress=False))
    assert policy.config.env_state_feature.shape == (4 * 13,) and hasattr(policy, "selection_head")
    batch = pre(default_collate([pick_mini.lerobot[i] for i in (3, 40)]))
    policy.eval()
    state, energies = policy._relations(batch)
    _, boxes, _, size = policy._pair_features(batch)
    pick = energies.argmax(-1)
    assert torch.allclose(state[OBS_ENV_STATE], box_features(boxes[:, 1:], size, 6)[torch.arange(2), pick])
    # Another encoder changes what the head scores, not what ACT is given for the object it picks.
    assert torch.equal(*_actions_before_and_after_another_encoder(policy, batch, pick))
    # an ACT that reads the embedding too: the same change moves its actions
    full = ADVAEACTConfig(encoder=str(encoder_dir), act_reads_pair_features=True, **SMALL_ACT)
    policy, pre, _ = load_policy(
        train_policy(pick_mini, full, tmp_path / "full", steps=2, batch_size=4, progress=False)
    )
    policy.eval()
    batch = pre(default_collate([pick_mini.lerobot[i] for i in (3, 40)]))
    pick = policy._relations(batch)[1].argmax(-1)
    assert not torch.equal(*_actions_before_and_after_another_encoder(policy, batch, pick))


def _actions_before_and_after_another_encoder(policy, batch, pick):
    """Action chunks of ``batch`` before and after the pair encoder's weights change, the head kept on ``pick``."""
    base = policy.predict_action_chunk(dict(batch))
    with torch.no_grad():
        for p in policy.pair_encoder.parameters():
            p.mul_(1.5)
    policy.selection_head.forward = lambda x: torch.nn.functional.one_hot(pick, 4).float()[:, : x.shape[1]]
    return base, policy.predict_action_chunk(dict(batch))


def test_held_selection_follows_the_first_pick_when_the_arm_hides_it(trained, pick_mini, tmp_path):
    import shutil

    from torch.utils.data import default_collate

    policy, pre, _ = load_policy(trained)
    assert policy.config.hold_selection  # the default for new policies
    policy.eval()
    batch = pre(default_collate([pick_mini.lerobot[3]]))
    first = int(policy.select_object(batch))
    hidden = dict(batch)
    hidden["observation.boxes"] = batch["observation.boxes"].clone().view(1, -1, 4)
    hidden["observation.boxes"][0, first] = -1.0  # the arm now hides the object the head picked
    hidden["observation.boxes"] = hidden["observation.boxes"].view(1, -1)
    assert int(policy.select_object(hidden)) == first  # held for the episode
    policy.reset()  # a new episode picks again, and cannot pick what it does not see
    assert int(policy.select_object(hidden)) != first
    policy.config.hold_selection = False
    policy.reset()
    assert int(policy.select_object(batch)) == first and int(policy.select_object(hidden)) != first
    # a policy saved before hold_selection existed keeps picking again every chunk
    old = shutil.copytree(trained, tmp_path / "old")
    cfg = json.loads((old / "config.json").read_text())
    assert cfg.pop("hold_selection") is True
    (old / "config.json").write_text(json.dumps(cfg))
    assert load_policy(old)[0].config.hold_selection is False
