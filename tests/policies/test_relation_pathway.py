"""The relation pathway shared by advae_act and advae_diffusion: a frozen pair encoder's embeddings computed once
per frame (``FrameCache``) stand in for the pair crops at every training step, with the same training."""

import pytest
import torch

from advae_hub.models import ADVAE
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.advae_diffusion import ADVAEDiffusionConfig
from advae_hub.policies.relation_pathway import PAIR_EMBEDDINGS
from advae_hub.policies.training import FrameCache, load_policy, train_policy

pytestmark = pytest.mark.slow  # trains policies on a recorded demo set

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}
SMALL = {
    "act": lambda enc: ADVAEACTConfig(encoder=enc, dim_model=32, dim_feedforward=64, n_heads=2),
    "diffusion": lambda enc: ADVAEDiffusionConfig(
        encoder=enc, down_dims=(16, 32), diffusion_step_embed_dim=16, horizon=8, n_action_steps=4, drop_n_last_frames=3
    ),
}


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    torch.manual_seed(0)
    return ADVAE(**NARROW).eval().save_pretrained(tmp_path_factory.mktemp("enc") / "advae")


@pytest.mark.parametrize("family", ["act", "diffusion"])
def test_cached_pair_embeddings_replace_the_encoder_in_training_steps_and_train_the_same_weights(
    family, pick_mini, encoder_dir, tmp_path
):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    runs = {
        cached: train_policy(
            pick_mini,
            SMALL[family](str(encoder_dir)),
            tmp_path / f"cached-{cached}",
            steps=3,
            batch_size=4,
            progress=False,
            cache_frames=cached,
        )
        for cached in (True, False)
    }
    weights = [load_policy(runs[c])[0].state_dict() for c in (True, False)]
    assert weights[0].keys() == weights[1].keys()
    for k, v in weights[0].items():
        torch.testing.assert_close(v, weights[1][k], rtol=1e-5, atol=1e-6, msg=k)

    policy, pre, _ = load_policy(runs[True])
    ds = LeRobotDataset(
        pick_mini.recipe.name,
        root=pick_mini.root,
        video_backend="pyav",
        episodes=[0],
        delta_timestamps=resolve_delta_timestamps(policy.config, pick_mini.lerobot.meta),
    )
    collate = torch.utils.data.default_collate
    cache = FrameCache(
        ds, progress=False, embed=lambda items: policy.pair_embeddings(pre(collate(items))), embed_chunk=8
    )
    items = [cache[i] for i in range(0, len(cache), max(1, len(cache) // 6))][:6]
    assert all(PAIR_EMBEDDINGS in it for it in items)
    frames = items[0]["observation.images.front"].shape[:-3]  # () for ACT, (T,) for Diffusion's windows
    assert items[0][PAIR_EMBEDDINGS].shape == (*frames, policy.config.n_objects - 1, NARROW["latent_dim"])

    calls = []
    policy.pair_encoder.register_forward_hook(lambda *_: calls.append(1))
    policy.train()
    losses = {}
    for cached in (True, False):
        batch = collate([it if cached else {k: v for k, v in it.items() if k != PAIR_EMBEDDINGS} for it in items])
        calls.clear()
        torch.manual_seed(0)  # Diffusion Policy draws its noise and timesteps
        losses[cached] = policy.forward(pre(batch))[0]
        assert bool(calls) is not cached  # cut and encoded only without the cached embeddings
    torch.testing.assert_close(losses[True], losses[False], rtol=1e-5, atol=1e-6)


def test_a_finetuned_encoder_and_the_pixels_only_baseline_get_no_cached_embeddings(pick_mini, encoder_dir):
    from lerobot.policies.factory import make_policy

    cfg = ADVAEACTConfig(encoder=str(encoder_dir), freeze_encoder=False, dim_model=32, dim_feedforward=64, n_heads=2)
    policy = make_policy(cfg, ds_meta=pick_mini.lerobot.meta)
    batch = torch.utils.data.default_collate([pick_mini.lerobot[i] for i in range(4)])
    assert policy.pair_embeddings(batch) is None  # its features change at every step
    pixels = make_policy(
        ADVAEACTConfig(object_selection="none", dim_model=32, dim_feedforward=64, n_heads=2),
        ds_meta=pick_mini.lerobot.meta,
    )
    assert pixels.pair_embeddings(batch) is None  # no pair encoder at all
