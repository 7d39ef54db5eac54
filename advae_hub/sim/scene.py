"""The one tabletop scene builder: lights, table, camera and catalog objects, shared by every SAPIEN scene.

The renderer (``sim.renderer``, kinematic objects, no physics) and the arm env (``robot.env``, dynamic
objects with collision shapes) both build their scenes here, so an object sits and looks the same in both.
Every OBJ mesh, a user catalog's or a generated one (half-sphere, cone), is centred on its bounding box, so
an object's pose is the centre of its box, as ``ObjectSpec.half_extents`` and the layout sampler assume.

SAPIEN is imported inside functions only: importing this module must not need Vulkan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .camera import CameraConfig
from .catalog import ObjectSpec
from .device import RenderDeviceError, configure_vulkan_env, no_device_message
from .meshes import cached_mesh, cone_obj, frustum_obj, half_sphere_obj, obj_bounds

TABLE_HALF = (0.8, 0.8, 0.02)  # large enough to fill the view behind the objects
TABLE_CENTER = (0.3, 0.0)  # x, y of the table top's centre; its top is at z = 0
TABLE_COLOR = (0.78, 0.74, 0.68, 1.0)
AMBIENT_LIGHT = (0.45, 0.45, 0.45)
SUN_DIRECTION = (0.4, 0.3, -1.0)
SUN_COLOR = (0.7, 0.7, 0.7)
# SAPIEN's cylinder runs along x; this rotation stands it up along z.
_UPRIGHT = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)


@dataclass(frozen=True)
class Collision:
    """Collision shapes for an object or the table: their physical material (a ``sapien.physx.PhysxMaterial``)
    and, for dynamic objects, their density in kg/m^3."""

    material: object
    density: float = 1000.0


def import_sapien():
    configure_vulkan_env()
    import sapien  # noqa: PLC0415  (kept local: importing the package must not need Vulkan)

    return sapien


def new_render_system():
    # A RenderSystem is one scene's render world (two scenes sharing one would see each other's objects);
    # SAPIEN keeps the Vulkan context and compiled pipelines process-wide, so later ones are cheap.
    sapien = import_sapien()
    try:
        return sapien.render.RenderSystem()
    except RuntimeError as e:
        raise RenderDeviceError(no_device_message(e)) from e


def new_scene(timestep: float | None = None):
    """A SAPIEN scene with a CPU physics system and its own render system; RenderDeviceError without Vulkan."""
    sapien = import_sapien()
    render_system = new_render_system()
    try:
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), render_system])
    except RuntimeError as e:
        raise RenderDeviceError(no_device_message(e)) from e
    if timestep is not None:
        scene.set_timestep(timestep)
    return scene


def add_lights(scene) -> None:
    scene.set_ambient_light(list(AMBIENT_LIGHT))
    scene.add_directional_light(list(SUN_DIRECTION), list(SUN_COLOR))


def build_table(scene, collision: Collision | None = None):
    """The static table, top face at z = 0; with ``collision`` it is also a physical box."""
    sapien = import_sapien()
    b = scene.create_actor_builder()
    pose = sapien.Pose([TABLE_CENTER[0], TABLE_CENTER[1], -TABLE_HALF[2]])
    if collision is not None:
        b.add_box_collision(pose=pose, half_size=list(TABLE_HALF), material=collision.material)
    mat = sapien.render.RenderMaterial(base_color=list(TABLE_COLOR), roughness=0.9)
    b.add_box_visual(pose=pose, half_size=list(TABLE_HALF), material=mat)
    return b.build_static(name="table")


def add_camera(scene, camera: CameraConfig, image_size: int, shader: str = "minimal", name: str = "front"):
    """A square camera at ``camera``'s pose. ``shader`` is SAPIEN's shader pack, set process-wide and read
    when a camera is created."""
    sapien = import_sapien()
    sapien.render.set_camera_shader_dir(shader)
    cam = scene.add_camera(name, image_size, image_size, math.radians(camera.fovy_deg), camera.near, camera.far)
    cam.set_entity_pose(sapien.Pose(list(camera.eye), list(camera.quaternion_wxyz())))
    return cam


def mesh_file(spec: ObjectSpec) -> tuple[str, tuple[float, float, float], float]:
    """The OBJ file of a half-sphere, cone, frustum or mesh object, the offset that centres its scaled bounding box on
    the object's origin, and its uniform scale."""
    if spec.shape == "half_sphere":
        path = str(cached_mesh("half_sphere", half_sphere_obj()))
    elif spec.shape == "cone":  # a unit-radius cone of the spec's aspect ratio, scaled by the radius
        radius, half_height = spec.size
        path = str(cached_mesh("cone", cone_obj(round(2 * half_height / radius, 6))))
    elif spec.shape == "frustum":  # a unit-base-radius frustum of the spec's proportions, scaled by the radius
        radius, top_radius, half_height = spec.size
        path = str(
            cached_mesh("frustum", frustum_obj(round(top_radius / radius, 6), round(2 * half_height / radius, 6)))
        )
    elif spec.shape == "mesh":
        path = str(spec.mesh_path)
    else:
        raise ValueError(f"object {spec.name!r} is a {spec.shape!r}, not a mesh")
    scale = spec.size[0]
    lo, hi = obj_bounds(path)
    offset = tuple(-(low + high) / 2 * scale for low, high in zip(lo, hi))
    return path, offset, scale  # type: ignore[return-value]


def build_object(scene, spec: ObjectSpec, collision: Collision | None = None, dynamic: bool = False):
    """One catalog object, centred on its pose's origin: a kinematic visual-only actor, or with ``collision``
    also collision shapes of the same geometry; ``dynamic=True`` (needs ``collision``) makes it a rigid body
    that physics moves."""
    if dynamic and collision is None:
        raise ValueError(f"object {spec.name!r}: a dynamic actor needs collision shapes (pass collision=...)")
    sapien = import_sapien()
    b = scene.create_actor_builder()
    mat = sapien.render.RenderMaterial(base_color=list(spec.color), roughness=0.6, metallic=0.0)
    phys = {} if collision is None else {"material": collision.material, "density": collision.density}
    s = spec.size
    if spec.shape == "box":
        b.add_box_visual(half_size=list(s), material=mat)
        if collision is not None:
            b.add_box_collision(half_size=list(s), **phys)
    elif spec.shape == "cylinder":
        pose = sapien.Pose(q=list(_UPRIGHT))
        b.add_cylinder_visual(pose=pose, radius=s[0], half_length=s[1], material=mat)
        if collision is not None:
            b.add_cylinder_collision(pose=pose, radius=s[0], half_length=s[1], **phys)
    elif spec.shape == "sphere":
        b.add_sphere_visual(radius=s[0], material=mat)
        if collision is not None:
            b.add_sphere_collision(radius=s[0], **phys)
    elif spec.shape == "capsule":  # SAPIEN's capsule runs along x: it lies on the table, as half_extents says
        b.add_capsule_visual(radius=s[0], half_length=s[1], material=mat)
        if collision is not None:
            b.add_capsule_collision(radius=s[0], half_length=s[1], **phys)
    else:  # half_sphere, cone, frustum or mesh: the collision shape is the mesh's convex hull
        path, offset, scale = mesh_file(spec)
        pose = sapien.Pose(list(offset))
        b.add_visual_from_file(path, pose=pose, scale=[scale] * 3, material=mat)
        if collision is not None:
            b.add_convex_collision_from_file(path, pose=pose, scale=[scale] * 3, **phys)
    return b.build(name=spec.name) if dynamic else b.build_kinematic(name=spec.name)
