"""The capsule and cone primitives: their generated geometry, how they render, and where they sit."""

import numpy as np
import pytest

from advae_hub.sim.catalog import ObjectSpec
from advae_hub.sim.layout import SceneConfig, sample_layout, scene_rng
from advae_hub.sim.meshes import cone_obj

from ..helpers import closed_and_outward, shapes_catalog

RED = (0.9, 0.1, 0.1, 1.0)


def test_cone_mesh_is_closed_outward_and_unit_radius():
    v, vol = closed_and_outward(cone_obj(1.5, segments=48))
    np.testing.assert_allclose(v.min(0), [-1, -1, 0], atol=1e-6)
    np.testing.assert_allclose(v.max(0), [1, 1, 1.5], atol=1e-6)
    assert vol == pytest.approx(np.pi * 1.5 / 3, rel=0.01)  # positive: faces point out
    with pytest.raises(ValueError, match="multiple of 4"):
        cone_obj(1.0, segments=30)


def test_capsule_and_cone_sizes_and_extents():
    cat = shapes_catalog()
    cat.validate()
    capsule, cone = cat.objects[1], cat.objects[2]
    assert capsule.half_extents() == pytest.approx((0.032, 0.012, 0.012))  # lying along x: half_length + radius
    assert cone.half_extents() == pytest.approx((0.022, 0.022, 0.025))
    with pytest.raises(ValueError, match=r"'capsule' takes 2 size values \(radius, half_length\)"):
        ObjectSpec("c", "capsule", (0.01,), RED).validate()
    with pytest.raises(ValueError, match=r"'cone' takes 2 size values \(radius, half_height\)"):
        ObjectSpec("c", "cone", (0.01, 0.02, 0.03), RED).validate()


def test_capsule_and_cone_fill_their_half_extents(renderer):
    import sapien

    from advae_hub.sim.renderer import SceneRenderer

    cfg = SceneConfig(catalog=shapes_catalog(), image_size=128, random_yaw=False)
    r = SceneRenderer(cfg)
    lay = sample_layout(cfg, scene_rng(3, 0))
    r.render(lay)
    for k, oid in enumerate(lay.object_ids):
        body = r.actors[oid].find_component_by_type(sapien.render.RenderBodyComponent)
        lo, hi = body.compute_global_aabb_tight()
        np.testing.assert_allclose((lo + hi) / 2, lay.positions[k], atol=1e-5)
        np.testing.assert_allclose((hi - lo) / 2, cfg.catalog.objects[oid].half_extents(), atol=2e-4)
        assert lo[2] == pytest.approx(0.0, abs=1e-5)  # resting on the table top


def _projected_box(cfg, position, half, yaw) -> np.ndarray:
    hx, hy, hz = half
    c, s = np.cos(yaw), np.sin(yaw)
    corners = [
        [position[0] + c * x - s * y, position[1] + s * x + c * y, position[2] + z]
        for x in (-hx, hx)
        for y in (-hy, hy)
        for z in (-hz, hz)
    ]
    uv = cfg.camera.project(np.asarray(corners), cfg.image_size)
    return np.concatenate([uv.min(0), uv.max(0)])


def test_capsule_and_cone_render_plausible_masks_and_boxes(renderer):
    from advae_hub.sim.renderer import SceneRenderer

    cfg = SceneConfig(catalog=shapes_catalog(), image_size=128)
    r = SceneRenderer(cfg)
    for i in range(4):
        lay = sample_layout(cfg, scene_rng(8, i))
        out = r.render(lay)
        for k, oid in enumerate(lay.object_ids):
            spec = cfg.catalog.objects[oid]
            box, mask = out.boxes[k], out.masks[k]
            if spec.reference:
                continue
            outer = _projected_box(cfg, lay.positions[k], spec.half_extents(), lay.yaws[k])
            # the mask lies inside the projection of the object's oriented bounding box ...
            assert outer[0] - 1.5 <= box[0] and outer[1] - 1.5 <= box[1], (spec.name, box, outer)
            assert box[2] <= outer[2] + 1.5 and box[3] <= outer[3] + 1.5, (spec.name, box, outer)
            # ... spans most of it (a round shape misses the box's corners, not its extent) ...
            w, h = box[2] - box[0] + 1, box[3] - box[1] + 1
            assert w >= 0.6 * (outer[2] - outer[0]) and h >= 0.5 * (outer[3] - outer[1]), (spec.name, box, outer)
            # ... fills its own pixel box like a solid, and shows the object's colour
            fill = out.visible_px[k] / (w * h)
            assert 0.45 <= fill <= 0.98, (spec.name, fill)
            px = out.image[mask].astype(int)
            main = int(np.argmax(spec.color[:3]))
            others = [c for c in range(3) if c != main]
            assert (px[:, main] > px[:, others].max(axis=1)).mean() > 0.9, spec.name
