import dataclasses
import math

import numpy as np
import pytest

from advae_hub.sim.catalog import Catalog, ObjectSpec, get_catalog, paper_catalog
from advae_hub.sim.layout import (
    RELATIONS,
    SceneConfig,
    compute_relations,
    relation_of_angle,
    sample_layout,
    scene_rng,
)


def _angle_gap(a, b):
    return abs((a - b + 180) % 360 - 180)


def test_layout_constraints_over_many_seeds():
    cfg = SceneConfig()
    cat = cfg.catalog
    for i in range(300):
        lay = sample_layout(cfg, scene_rng(0, i))
        assert lay.object_ids[0] == cat.reference_index
        assert sorted(lay.object_ids.tolist()) == list(range(len(cat.objects)))
        # reference near the centre
        assert np.all(np.abs(lay.positions[0, :2]) <= cfg.reference_half_range + 1e-12)
        angles = lay.world_angle_deg[1:]
        for a in range(len(angles)):
            for b in range(a + 1, len(angles)):
                assert _angle_gap(angles[a], angles[b]) >= cfg.min_angle_sep_deg
        # stored angle and distance agree with the positions
        d = lay.positions[1:, :2] - lay.positions[0, :2]
        np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), lay.world_distance[1:], atol=1e-9)
        np.testing.assert_allclose(
            [_angle_gap(math.degrees(math.atan2(y, x)), a) for (x, y), a in zip(d, angles)], 0, atol=1e-6
        )
        # no overlaps: footprints plus the gap never intersect
        specs = [cat.objects[k] for k in lay.object_ids]
        for a in range(len(specs)):
            for b in range(a + 1, len(specs)):
                dist = np.linalg.norm(lay.positions[a, :2] - lay.positions[b, :2])
                assert dist >= specs[a].footprint_radius() + specs[b].footprint_radius() + cfg.min_gap - 1e-12
        # resting on the table
        np.testing.assert_allclose(lay.positions[:, 2], [s.half_extents()[2] for s in specs])
        # fully in view: the centres project inside the image
        uv = cfg.camera.project(lay.positions, cfg.image_size)
        assert np.all((uv > 0) & (uv < cfg.image_size))


def test_sampler_is_deterministic_and_seed_sensitive():
    cfg = SceneConfig()
    a = sample_layout(cfg, scene_rng(3, 17))
    b = sample_layout(cfg, scene_rng(3, 17))
    c = sample_layout(cfg, scene_rng(3, 18))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.object_ids, b.object_ids)
    assert not np.allclose(a.positions, c.positions)


def test_relations_agree_with_geometry():
    cfg = SceneConfig()
    for i in range(200):
        lay = sample_layout(cfg, scene_rng(1, i))
        rel = compute_relations(cfg, lay)
        uv = rel.image_center
        for k in range(1, len(lay.object_ids)):
            du, dv = uv[k, 0] - uv[0, 0], uv[0, 1] - uv[k, 1]
            name = RELATIONS[rel.relation[k]]
            if name == "right":
                assert du > 0 and abs(du) >= abs(dv) - 1e-9
            elif name == "left":
                assert du < 0 and abs(du) >= abs(dv) - 1e-9
            elif name == "top":
                assert dv > 0 and abs(dv) >= abs(du) - 1e-9
            else:
                assert dv < 0 and abs(dv) >= abs(du) - 1e-9
            assert rel.axis[k] == int(abs(dv) > abs(du))
        # the "top" target is the object pointing most upwards from the reference
        up = (uv[0, 1] - uv[1:, 1]) / np.hypot(uv[1:, 0] - uv[0, 0], uv[0, 1] - uv[1:, 1])
        assert rel.target[RELATIONS.index("top")] == 1 + int(np.argmax(up))


def test_camera_top_of_image_is_far_side_of_table():
    cfg = SceneConfig()
    near, far = cfg.camera.project(np.array([[-0.05, 0, 0], [0.05, 0, 0]]), cfg.image_size)
    assert far[1] < near[1]  # farther from the camera (+x) is higher in the image
    left, right = cfg.camera.project(np.array([[0, 0.05, 0], [0, -0.05, 0]]), cfg.image_size)
    assert left[0] < right[0]  # world +y is image left


def test_relation_sectors():
    got = relation_of_angle(np.array([0.0, 44.9, 45.0, 134.9, 135.0, -135.0, -134.9, -45.0, -44.9]))
    want = ["right", "right", "top", "top", "left", "left", "bottom", "bottom", "right"]
    assert [RELATIONS[g] for g in got] == want


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(image_size=32), "under 64"),
        (dict(objects_per_scene=14, min_angle_sep_deg=30), "at most 11 objects fit"),
        # the reference + 12 at 30 degrees: only an exact 30-degree spacing works, never drawn at random
        (dict(objects_per_scene=13, min_angle_sep_deg=30), r"at most 11 objects fit.*objects_per_scene to 12 or less"),
        (dict(objects_per_scene=5, min_angle_sep_deg=90), r"at most 3 objects fit.*min_angle_sep_deg under 90"),
        (dict(min_angle_sep_deg=100), "at most 3 objects fit"),
        (dict(distance_range=(0.01, 0.03)), r"ends before 0.0\d+ m, the closest .* raise distance_range's high end"),
        (dict(distance_range=(0.2, 0.1)), "distance_range"),
    ],
)
def test_bad_scene_configs_fail_clearly(change, match):
    cat = paper_catalog()
    if change.get("objects_per_scene", 0) > len(cat.objects):
        extra = tuple(ObjectSpec(f"o{k}", "box", (0.01, 0.01, 0.01), (0.5, 0.5, 0.5, 1.0)) for k in range(12))
        cat = Catalog("big", cat.objects + extra)
    with pytest.raises(ValueError, match=match):
        SceneConfig(catalog=cat, **change).validate()


def test_feasible_edge_configs_still_validate():
    SceneConfig(min_angle_sep_deg=89.9).validate()  # 4 objects around the reference, just under 360 degrees
    SceneConfig(distance_range=(0.01, 0.07)).validate()  # the nearest spot is 0.0686 m


def test_bad_catalogs_fail_clearly():
    cat = paper_catalog()
    no_ref = Catalog("x", tuple(dataclasses.replace(o, reference=False) for o in cat.objects))
    with pytest.raises(ValueError, match="reference"):
        no_ref.validate()
    zero = Catalog("z", cat.objects[:1] + (ObjectSpec("flat", "box", (0.02, 0.0, 0.02), (1, 0, 0, 1)),))
    with pytest.raises(ValueError, match="zero-size"):
        zero.validate()
    with pytest.raises(ValueError, match="unknown shape"):
        ObjectSpec("t", "torus", (0.1,), (1, 0, 0, 1)).validate()
    with pytest.raises(KeyError, match="built-in catalogs"):
        get_catalog("nope")


def test_objects_per_scene_subsets_the_catalog():
    cfg = SceneConfig(catalog=get_catalog("paper"), objects_per_scene=3)
    seen = set()
    for i in range(50):
        lay = sample_layout(cfg, scene_rng(0, i))
        assert len(lay.object_ids) == 3 and lay.object_ids[0] == cfg.catalog.reference_index
        seen.update(lay.object_ids[1:].tolist())
    assert seen == set(cfg.catalog.others)
