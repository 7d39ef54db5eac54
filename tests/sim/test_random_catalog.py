"""The randomised training set's catalog: a procedural family that keeps the novel set's shapes and colours
out, with scenes that each draw their objects from it."""

import colorsys
from collections import Counter

from advae_hub.data.registry import get_dataset_entry
from advae_hub.sim.catalog import EXCLUDED_HUES_DEG, RANDOM_SHAPES, get_catalog, novel_catalog, paper_catalog
from advae_hub.sim.layout import sample_layout, scene_rng


def test_the_family_keeps_the_novel_objects_out():
    cat = get_catalog("random")
    cat.validate()
    assert cat == get_catalog("random")  # a pure function of its seed
    assert cat.objects[:5] == paper_catalog().objects  # the paper's objects, then the procedural ones
    assert [o.name for o in cat.objects if o.reference] == ["green_cube"]
    family = cat.objects[5:]
    assert len(family) == 40 and set(Counter(o.shape for o in family)) == set(RANDOM_SHAPES)
    novel = {(o.shape, tuple(sorted(o.size))) for o in novel_catalog().objects if not o.reference}
    for o in family:
        h, s, _ = colorsys.rgb_to_hsv(*o.color[:3])
        assert s >= 0.6 - 1e-3, o  # no white or grey
        assert not any(lo <= 360 * h < hi for lo, hi in EXCLUDED_HUES_DEG.values()), (
            o
        )  # no novel hue, no reference green
        assert o.shape != "sphere"
        for shape, size in novel:
            assert not (o.shape == shape and all(abs(a - b) <= 0.25 * b for a, b in zip(sorted(o.size), size))), o
    assert len({o.color for o in family}) == len(family) and len({o.name for o in cat.objects}) == len(cat.objects)


def test_each_scene_of_the_random_set_draws_its_own_objects():
    r = get_dataset_entry("advae-hub/tabletop-relations-random").recipe
    assert r.scene.n_objects == 5 and len(r.scene.catalog.objects) == 45
    drawn = [tuple(sample_layout(r.scene, scene_rng(r.seed, i)).object_ids.tolist()) for i in range(60)]
    assert all(ids[0] == 0 and len(set(ids)) == 5 for ids in drawn)  # the reference first, four others
    assert len({frozenset(ids[1:]) for ids in drawn}) > 50  # object sets differ from scene to scene
    assert len({i for ids in drawn for i in ids[1:]}) > 35  # and cover the family
