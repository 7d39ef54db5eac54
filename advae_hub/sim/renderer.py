"""SAPIEN rendering of a layout: colour image, per-object masks and exact pixel boxes.

The scene (lights, table, camera, objects) comes from ``sim.scene``, the builder the arm env shares; SAPIEN
is imported there and in advae_hub.robot only. Pipeline compilation makes the first frame of a
process take 10-25 s on lavapipe, so one ``SceneRenderer`` (one scene with every catalog object built once)
is created per process and reused; objects not in the current layout are parked out of view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .layout import Layout, SceneConfig
from .scene import add_camera, add_lights, build_object, build_table, import_sapien, new_render_system, new_scene

_PARK = (0.0, 0.0, -10.0)  # below the table, outside the camera's frustum
# Shader packs shipped with SAPIEN and where each puts the per-actor segmentation id.
_SEGMENTATION = {"minimal": ("PositionSegmentation", 3), "default": ("Segmentation", 1)}


@dataclass
class RenderedScene:
    """One rendered layout. ``boxes`` are (N, 4) x1, y1, x2, y2 pixel boxes of each object's visible mask
    (inclusive pixel edges, so x2 - x1 + 1 is the width); ``visible_px`` counts mask pixels."""

    image: np.ndarray  # (H, W, 3) uint8
    masks: np.ndarray  # (N, H, W) bool
    boxes: np.ndarray  # (N, 4) float32
    visible_px: np.ndarray  # (N,) int64


def render_device_name() -> str:
    """The device SAPIEN renders on, or raise RenderDeviceError with what to install."""
    dev = getattr(new_render_system(), "device", None)
    return getattr(dev, "name", None) or str(dev)


class SceneRenderer:
    """Renders layouts of one SceneConfig. Create once per process and call ``render`` many times.

    ``shader="minimal"`` (forward shading, one pass) renders about 3x faster on lavapipe than SAPIEN's
    deferred ``"default"`` pack (4.5 vs 13 ms per 256 px frame measured here) with the same geometry and masks.
    """

    def __init__(self, cfg: SceneConfig, shader: str = "minimal"):
        cfg.validate()
        if shader not in _SEGMENTATION:
            raise ConfigError(f"shader must be one of {sorted(_SEGMENTATION)}, got {shader!r}")
        self.cfg = cfg
        sapien = self._sapien = import_sapien()
        self._seg_picture, self._seg_channel = _SEGMENTATION[shader]
        self.scene = new_scene()
        add_lights(self.scene)
        build_table(self.scene)
        self.actors = [build_object(self.scene, spec) for spec in cfg.catalog.objects]
        for a in self.actors:
            a.set_pose(sapien.Pose(_PARK))
        self.camera = add_camera(self.scene, cfg.camera, cfg.image_size, shader=shader)
        self._ids = np.array([a.per_scene_id for a in self.actors], dtype=np.int64)
        self._materials = [_materials(a, sapien) for a in self.actors]
        self._recolored: set[int] = set()

    def render(self, layout: Layout, colors=None) -> RenderedScene:
        """``colors``: one RGBA per object of the layout, in its order, that this render shows instead of the
        catalog's (a counterfactual render; the next render without them shows the catalog's again)."""
        sapien = self._sapien
        used = {int(i) for i in layout.object_ids}
        quats = layout.quaternions()
        for k, oid in enumerate(layout.object_ids):
            self.actors[oid].set_pose(sapien.Pose(list(layout.positions[k]), list(quats[k])))
        self._set_colors(layout, colors)
        for oid, a in enumerate(self.actors):
            if oid not in used:
                a.set_pose(sapien.Pose(_PARK))
        self.scene.update_render()
        self.camera.take_picture()
        rgba = self.camera.get_picture("Color")
        seg = self.camera.get_picture(self._seg_picture)[..., self._seg_channel]
        # float RGBA -> uint8 RGB, round half up, on the whole contiguous array and then the RGB slice: 5x faster
        # than the same arithmetic on the strided RGB view (0.8 vs 4.1 ms at 256 px), bit for bit the same values,
        # and single-threaded (a thread pool spinning after its work slows lavapipe's render threads).
        np.multiply(rgba, np.float32(255.0), out=rgba)
        np.add(rgba, np.float32(0.5), out=rgba)
        np.clip(rgba, 0, 255, out=rgba)
        image = np.ascontiguousarray(rgba.astype(np.uint8)[..., :3])
        ids = self._ids[layout.object_ids].astype(seg.dtype)
        masks = seg[None, :, :] == ids[:, None, None]
        boxes, visible = mask_boxes(masks)
        return RenderedScene(image=image, masks=masks, boxes=boxes, visible_px=visible)

    def _set_colors(self, layout: Layout, colors) -> None:
        objects = self.cfg.catalog.objects
        for oid in self._recolored:  # undo the last counterfactual render
            for m in self._materials[oid]:
                m.set_base_color(list(objects[oid].color))
        self._recolored = set()
        if colors is None:
            return
        if len(colors) != len(layout.object_ids):
            raise ValueError(
                f"colors needs one RGBA per object of the layout ({len(layout.object_ids)}), got {len(colors)}"
            )
        for oid, color in zip(layout.object_ids, colors):
            for m in self._materials[int(oid)]:
                m.set_base_color(list(color))
            self._recolored.add(int(oid))


def _materials(actor, sapien) -> list:
    """The render materials of an actor's visual shapes (a mesh file's parts each have their own)."""
    body = actor.find_component_by_type(sapien.render.RenderBodyComponent)
    out = []
    for shape in body.render_shapes:
        parts = getattr(shape, "parts", None) or [shape]
        out += [part.material for part in parts]
    return out


def mask_boxes(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, W) bool masks -> (N, 4) inclusive pixel boxes (-1 where empty) and visible pixel counts."""
    boxes = np.full((len(masks), 4), -1.0, dtype=np.float32)
    visible = np.zeros(len(masks), dtype=np.int64)
    for k, m in enumerate(masks):  # numpy row/column scans: 10x cheaper than masks_to_boxes here
        cols, rows = np.flatnonzero(m.any(axis=0)), np.flatnonzero(m.any(axis=1))
        if len(cols):
            boxes[k] = (cols[0], rows[0], cols[-1], rows[-1])
            visible[k] = np.count_nonzero(m[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1])
    return boxes, visible
