"""SAPIEN rendering of a layout: colour image, per-object masks and exact pixel boxes.

SAPIEN is imported here and in advae_hub.robot (the arm scene) only. Pipeline compilation makes the first frame of a
process take 10-25 s on lavapipe, so one ``SceneRenderer`` (one scene with every catalog object built once)
is created per process and reused; objects not in the current layout are parked out of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ..errors import ConfigError
from .catalog import ObjectSpec
from .device import RenderDeviceError, configure_vulkan_env, no_device_message
from .layout import Layout, SceneConfig
from .meshes import cached_mesh, half_sphere_obj

_PARK = (0.0, 0.0, -10.0)  # below the table, outside the camera's frustum
_TABLE_HALF = (0.8, 0.8, 0.02)  # large enough to fill the view behind the objects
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


def import_sapien():
    configure_vulkan_env()
    import sapien  # noqa: PLC0415  (kept local: importing the package must not need Vulkan)

    return sapien


def render_device_name() -> str:
    """The device SAPIEN renders on, or raise RenderDeviceError with what to install."""
    dev = getattr(new_render_system(), "device", None)
    return getattr(dev, "name", None) or str(dev)


def new_render_system():
    # A RenderSystem is one scene's render world (two scenes sharing one would see each other's objects);
    # SAPIEN keeps the Vulkan context and compiled pipelines process-wide, so later ones are cheap.
    sapien = import_sapien()
    try:
        return sapien.render.RenderSystem()
    except RuntimeError as e:
        raise RenderDeviceError(no_device_message(e)) from e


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
        sapien = import_sapien()
        self._sapien = sapien
        self._seg_picture, self._seg_channel = _SEGMENTATION[shader]
        sapien.render.set_camera_shader_dir(shader)  # process-wide; read when a camera is created
        render_system = new_render_system()
        try:
            self.scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), render_system])
        except RuntimeError as e:
            raise RenderDeviceError(no_device_message(e)) from e
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.4, 0.3, -1.0], [0.7, 0.7, 0.7])
        self._add_table()
        self.actors = [self._build(spec) for spec in cfg.catalog.objects]
        for a in self.actors:
            a.set_pose(sapien.Pose(_PARK))
        cam = cfg.camera
        self.camera = self.scene.add_camera(
            "front", cfg.image_size, cfg.image_size, math.radians(cam.fovy_deg), cam.near, cam.far
        )
        self.camera.set_entity_pose(sapien.Pose(list(cam.eye), list(cam.quaternion_wxyz())))
        self._ids = np.array([a.per_scene_id for a in self.actors], dtype=np.int64)

    def _add_table(self) -> None:
        sapien = self._sapien
        b = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=[0.78, 0.74, 0.68, 1.0], roughness=0.9)
        b.add_box_visual(pose=sapien.Pose([0.3, 0, -_TABLE_HALF[2]]), half_size=list(_TABLE_HALF), material=mat)
        b.build_static(name="table")

    def _build(self, spec: ObjectSpec):
        sapien = self._sapien
        b = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=list(spec.color), roughness=0.6, metallic=0.0)
        s = spec.size
        if spec.shape == "box":
            b.add_box_visual(half_size=list(s), material=mat)
        elif spec.shape == "cylinder":
            # SAPIEN's cylinder runs along x; stand it up along z.
            q = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]
            b.add_cylinder_visual(pose=sapien.Pose(q=q), radius=s[0], half_length=s[1], material=mat)
        elif spec.shape == "sphere":
            b.add_sphere_visual(radius=s[0], material=mat)
        elif spec.shape == "half_sphere":
            path = cached_mesh("half_sphere", half_sphere_obj())
            # The unit dome's base is at z = 0; object centres sit at half height, so shift down by r/2.
            b.add_visual_from_file(
                str(path), pose=sapien.Pose([0, 0, -s[0] / 2]), scale=[s[0]] * 3, material=mat
            )
        else:  # mesh: centre the mesh's bounding box on the object centre
            from .catalog import _obj_bounds

            lo, hi = _obj_bounds(spec.mesh_path)
            c = [-(l + h) / 2 * s[0] for l, h in zip(lo, hi)]
            b.add_visual_from_file(spec.mesh_path, pose=sapien.Pose(c), scale=[s[0]] * 3, material=mat)
        return b.build_kinematic(name=spec.name)

    def render(self, layout: Layout) -> RenderedScene:
        sapien = self._sapien
        used = set(int(i) for i in layout.object_ids)
        quats = layout.quaternions()
        for k, oid in enumerate(layout.object_ids):
            self.actors[oid].set_pose(sapien.Pose(list(layout.positions[k]), list(quats[k])))
        for oid, a in enumerate(self.actors):
            if oid not in used:
                a.set_pose(sapien.Pose(_PARK))
        self.scene.update_render()
        self.camera.take_picture()
        rgba = self.camera.get_picture("Color")
        seg = self.camera.get_picture(self._seg_picture)[..., self._seg_channel]
        image = np.empty(rgba.shape[:2] + (3,), dtype=np.uint8)
        np.multiply(rgba[..., :3], 255.0, out=rgba[..., :3])
        np.add(rgba[..., :3], 0.5, out=rgba[..., :3])
        np.clip(rgba[..., :3], 0, 255, out=image, casting="unsafe")
        ids = self._ids[layout.object_ids].astype(seg.dtype)
        masks = seg[None, :, :] == ids[:, None, None]
        boxes, visible = mask_boxes(masks)
        return RenderedScene(image=image, masks=masks, boxes=boxes, visible_px=visible)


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
