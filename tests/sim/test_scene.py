"""The shared scene builder: every mesh is centred on its bounding box, so an actor's pose is its box centre."""

import numpy as np
import pytest

from advae_hub.sim.catalog import paper_catalog
from advae_hub.sim.layout import SceneConfig, sample_layout, scene_rng
from advae_hub.sim.scene import build_object, mesh_file

from ..helpers import OFF_CENTRE_BOX, off_centre_box_catalog


def test_mesh_offset_centres_the_scaled_bounding_box(tmp_path):
    cat = off_centre_box_catalog(tmp_path, scale=0.04)
    path, offset, scale = mesh_file(cat.objects[1])
    lo, hi = np.array(OFF_CENTRE_BOX)
    assert scale == 0.04 and path.endswith("off_centre_box.obj")
    np.testing.assert_allclose(offset, -(lo + hi) / 2 * 0.04)  # x: -2.5 units
    assert cat.objects[1].half_extents() == pytest.approx(tuple((hi - lo) / 2 * 0.04))
    _, dome, _ = mesh_file(paper_catalog().objects[paper_catalog().index("pink_half_sphere")])
    assert dome == pytest.approx((0.0, 0.0, -0.013))  # the unit dome's base is at z = 0: half its height down
    with pytest.raises(ValueError, match="not a mesh"):
        mesh_file(paper_catalog().objects[0])


def test_dynamic_object_needs_collision():
    with pytest.raises(ValueError, match="needs collision shapes"):
        build_object(None, paper_catalog().objects[0], dynamic=True)  # refused before the scene is touched


def test_rendered_objects_fill_their_half_extents_around_the_layout_position(tmp_path, renderer):
    import sapien

    from advae_hub.sim.renderer import SceneRenderer

    cfg = SceneConfig(catalog=off_centre_box_catalog(tmp_path), image_size=128, random_yaw=False)
    r = SceneRenderer(cfg)
    lay = sample_layout(cfg, scene_rng(1, 0))
    out = r.render(lay)
    assert (out.visible_px > 0).all()  # the off-centre mesh is in view where the layout put it
    for k, oid in enumerate(lay.object_ids):
        body = r.actors[oid].find_component_by_type(sapien.render.RenderBodyComponent)
        lo, hi = body.compute_global_aabb_tight()
        half = np.array(cfg.catalog.objects[oid].half_extents())
        np.testing.assert_allclose((lo + hi) / 2, lay.positions[k], atol=1e-5)
        np.testing.assert_allclose((hi - lo) / 2, half, atol=1e-5)
        assert lo[2] == pytest.approx(0.0, abs=1e-5)  # resting on the table top
