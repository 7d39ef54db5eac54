import colorsys
from pathlib import Path

import pytest

import advae_hub
from advae_hub.data.card import dataset_card
from advae_hub.data.registry import DatasetEntry, get_dataset_entry, register_dataset

from ..helpers import tiny_recipe

CARDS = Path(__file__).resolve().parents[2] / "dataset_cards"


def test_registry_has_paper_and_mini_with_pinned_checksums():
    full = get_dataset_entry("advae-hub/tabletop-relations")
    assert full.recipe.n_scenes == 2000 and full.recipe.scene.n_objects == 5  # 10,000 / 8,000 crops
    assert len(full.checksum) == 64
    mini = get_dataset_entry("advae-hub/tabletop-relations-mini@v1.0")
    assert mini.recipe.n_scenes < 500 and len(mini.checksum) == 64


def test_committed_cards_match_the_registry():
    carded = [e for e in map(get_dataset_entry, advae_hub.list_datasets()) if e.card]  # user datasets have none
    assert len(carded) >= 5
    for e in carded:
        text = (CARDS / e.card).read_text()
        assert text == dataset_card(e), f"dataset_cards/{e.card} is stale: run `advae-hub cards`"
        assert text.startswith("---\nlicense:") and "\n---\n" in text[4:]


def test_register_user_dataset():
    e = register_dataset(DatasetEntry(tiny_recipe(), None))
    assert "advae-hub/test-tiny@v1.0" in advae_hub.list_datasets()
    with pytest.raises(ValueError, match="already registered"):
        register_dataset(e)


def test_the_mesh_transfer_set_is_a_pinned_dataset_file_of_held_out_shapes_and_colours():
    from advae_hub.sim.catalog import RANDOM_SHAPES, _excluded_hue

    e = get_dataset_entry("advae-hub/tabletop-relations-meshes@v1.0")
    assert e.source.endswith("tabletop-relations-meshes.yaml") and e.pinned_in.endswith(".lock.json")
    assert len(e.checksum) == 64 and e.card == "tabletop-relations-meshes.md"
    others = [o for o in e.recipe.scene.catalog.objects if not o.reference]
    assert len(others) == 4 and all(o.shape == "mesh" and Path(o.mesh_path).is_file() for o in others)
    assert not {o.shape for o in others} & set(RANDOM_SHAPES)
    for o in others:  # the randomised training family draws none of these colours
        h, s, _ = colorsys.rgb_to_hsv(*o.color[:3])
        assert s < 0.6 or _excluded_hue(360 * h), o.name
