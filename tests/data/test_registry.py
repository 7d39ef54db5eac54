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
