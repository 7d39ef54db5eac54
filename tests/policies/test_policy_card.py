"""A saved ``advae_act`` policy carries its model card (README.md): what it is, the pair encoder it reads, its
demonstrations and training, and how to evaluate it; a policy built by hand, no dataset or training needed."""

import pytest
import torch
from huggingface_hub import ModelCard
from lerobot.configs.types import FeatureType, PolicyFeature

from advae_hub.models import ADVAE
from advae_hub.policies.advae_act import ADVAEACTConfig, ADVAEACTPolicy

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}
TINY_ACT = {"dim_model": 32, "dim_feedforward": 64, "n_heads": 2}


def _features() -> dict:
    """The recorded pick datasets' features (``advae_hub.robot.episodes``)."""
    return {
        "input_features": {
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 128, 128)),
            "observation.state": PolicyFeature(FeatureType.STATE, (9,)),
            "observation.boxes": PolicyFeature(FeatureType.ENV, (20,)),
        },
        "output_features": {"action": PolicyFeature(FeatureType.ACTION, (8,))},
    }


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    torch.manual_seed(0)
    return ADVAE(**NARROW).eval().save_pretrained(tmp_path_factory.mktemp("enc") / "advae")


def test_a_saved_policy_has_a_card_naming_its_encoder(encoder_dir, tmp_path):
    policy = ADVAEACTPolicy(ADVAEACTConfig(encoder=str(encoder_dir), **TINY_ACT, **_features()))
    out = tmp_path / "policy"
    policy.save_pretrained(
        out,
        card_kwargs={
            "episodes": "advae-hub/tabletop-pick@v1.1",
            "demos": 76,
            "frames": 3420,
            "steps": 2000,
            "batch_size": 8,
            "seed": 0,
        },
    )
    card = ModelCard.load(out / "README.md")
    assert card.data.library_name == "lerobot" and card.data.pipeline_tag == "robotics"
    assert "advae_act" in card.data.tags and card.data.datasets == ["advae-hub/tabletop-pick"]
    assert (
        f"**pair encoder:** `{encoder_dir}` (16-d pair embeddings, convs [8, 8, 16, 16, 16], 64 px crops), frozen"
        in card.text
    )
    assert "`advae-hub/tabletop-pick@v1.1`, 76 demonstrations (3420 frames)" in card.text
    assert "| training steps | 2000 |" in card.text and "| batch size | 8 |" in card.text
    assert "lerobot-eval --env.type=advae_tabletop" in card.text and "advae-hub eval-policy --policy" in card.text
    again = ADVAEACTPolicy.from_pretrained(out)  # the card does not get in the way of loading
    again.save_pretrained(tmp_path / "again")
    assert "the pair encoder saved in this checkpoint (16-d" in ModelCard.load(tmp_path / "again" / "README.md").text


def test_the_pixels_only_baseline_says_it_reads_no_encoder(tmp_path):
    cfg = ADVAEACTConfig(object_selection="none", encoder=None, act_sees_images=True, **TINY_ACT, **_features())
    ADVAEACTPolicy(cfg).save_pretrained(tmp_path / "pixels")
    text = ModelCard.load(tmp_path / "pixels" / "README.md").text
    assert "pixels-only baseline" in text and "**pair encoder:** none" in text and "not recorded with this save" in text
    assert "**object selection:** `none` (the pixels-only baseline" in text
