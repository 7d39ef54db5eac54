import numpy as np
import pytest

from advae_hub.sim.layout import SceneConfig, compute_relations, sample_layout, scene_rng
from advae_hub.sim.meshes import half_sphere_obj


def test_boxes_tightly_enclose_masks(renderer):
    cfg = renderer.cfg
    for i in range(5):
        lay = sample_layout(cfg, scene_rng(9, i))
        out = renderer.render(lay)
        assert out.image.shape == (cfg.image_size, cfg.image_size, 3) and out.image.dtype == np.uint8
        assert (out.visible_px > 0).all()
        for mask, box in zip(out.masks, out.boxes):
            rows, cols = np.nonzero(mask)
            assert box.tolist() == [cols.min(), rows.min(), cols.max(), rows.max()]
        # each object's projected centre falls inside its own box (the label geometry matches the render)
        uv = compute_relations(cfg, lay).image_center
        for (u, v), b in zip(uv, out.boxes):
            assert b[0] - 1 <= u <= b[2] + 1 and b[1] - 1 <= v <= b[3] + 1
        # object pixels carry the object's colour family: the reference (green) dominates in its mask
        ref = out.image[out.masks[0]].astype(int)
        assert (ref[:, 1] > ref[:, 0]).mean() > 0.9 and (ref[:, 1] > ref[:, 2]).mean() > 0.9


def test_rendering_is_deterministic(renderer):
    lay = sample_layout(renderer.cfg, scene_rng(4, 2))
    a = renderer.render(lay)
    renderer.render(sample_layout(renderer.cfg, scene_rng(4, 3)))
    b = renderer.render(lay)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.boxes, b.boxes)


def test_unused_objects_are_out_of_view(renderer):
    cfg = SceneConfig(objects_per_scene=3)
    from advae_hub.sim.renderer import SceneRenderer

    r = SceneRenderer(cfg)
    out = r.render(sample_layout(cfg, scene_rng(0, 0)))
    seg_ids = set(np.unique(r.camera.get_picture("PositionSegmentation")[..., 3]).tolist())
    used = sample_layout(cfg, scene_rng(0, 0)).object_ids
    hidden = [r.actors[k].per_scene_id for k in range(len(cfg.catalog.objects)) if k not in used]
    assert not seg_ids & set(hidden)
    assert out.boxes.shape == (3, 4)


def test_half_sphere_mesh_is_closed_and_outward():
    lines = half_sphere_obj(rings=6, segments=12).splitlines()
    v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])
    f = np.array([[int(x) - 1 for x in line.split()[1:]] for line in lines if line.startswith("f ")])
    assert v[:, 2].min() == 0 and np.isclose(v[:, 2].max(), 1)  # a dome, not a sphere
    # closed: every edge is shared by exactly two faces, in opposite directions
    edges = {}
    for a, b, c in f:
        for e in ((a, b), (b, c), (c, a)):
            edges[e] = edges.get(e, 0) + 1
    assert all(edges.get((b, a)) == 1 for (a, b) in edges)
    # outward: signed volume positive
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert vol == pytest.approx(2 / 3 * np.pi, rel=0.1)


@pytest.mark.slow  # a subprocess without Vulkan
def test_missing_vulkan_gives_the_install_message(tmp_path):
    import subprocess
    import sys

    code = (
        "from advae_hub.sim.renderer import render_device_name\n"
        "from advae_hub.sim.device import RenderDeviceError\n"
        "try:\n    render_device_name()\nexcept RenderDeviceError as e:\n    print('MSG', e)\n"
    )
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "VK_ICD_FILENAMES": str(tmp_path / "none.json")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert "MSG SAPIEN found no Vulkan rendering device" in out.stdout, out.stdout + out.stderr
    assert "mesa-vulkan-drivers" in out.stdout and "scripts/setup.sh" in out.stdout


def test_image_is_the_rounded_colour_picture(renderer):
    """The renderer's uint8 image is round-half-up of SAPIEN's float colour picture (the conversion was rewritten
    for speed: it must give the same pixels)."""
    lay = sample_layout(renderer.cfg, scene_rng(0, 3))
    r = renderer.render(lay)
    rgba = renderer.camera.get_picture("Color")  # the same frame, not converted yet
    expected = np.clip(rgba[..., :3] * np.float32(255.0) + np.float32(0.5), 0, 255).astype(np.uint8)
    assert r.image.dtype == np.uint8 and r.image.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(r.image, expected)


def test_rendered_crops_equal_crops_of_each_render(renderer):
    import torch

    from advae_hub.data.crops import CropConfig, rendered_crops, scene_crops

    layouts = [sample_layout(renderer.cfg, scene_rng(1, i)) for i in range(5)]
    cfg = CropConfig(size=32)
    batches = list(rendered_crops(renderer, layouts, cfg, batch=2))
    assert [len(b[0]) for b in batches] == [2, 2, 1]  # every layout, in order, the last batch short
    for rendered, objects, pairs in batches:
        for k, r in enumerate(rendered):
            img = torch.from_numpy(r.image).permute(2, 0, 1)[None].float() / 255
            o, p = scene_crops(img, torch.as_tensor(r.boxes)[None], cfg)
            torch.testing.assert_close(objects[k], o[0], rtol=0, atol=1e-6)
            torch.testing.assert_close(pairs[k], p[0], rtol=0, atol=1e-6)
    first = batches[0][0][0]
    np.testing.assert_array_equal(first.boxes, renderer.render(layouts[0]).boxes)
