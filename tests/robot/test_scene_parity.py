"""The renderer's scene and the arm's scene place a user mesh identically (both use sim.scene)."""

import numpy as np

from advae_hub.robot.env import ArmEnvConfig, TabletopArmEnv
from advae_hub.sim.layout import SceneConfig, sample_layout, scene_rng
from advae_hub.sim.renderer import SceneRenderer

from ..helpers import off_centre_box_catalog, shapes_catalog


def test_off_centre_mesh_sits_alike_in_renderer_and_arm_scenes(tmp_path, renderer):
    import sapien

    cfg = SceneConfig(catalog=off_centre_box_catalog(tmp_path), image_size=128)
    lay = sample_layout(cfg, scene_rng(2, 0))
    view = SceneRenderer(cfg)
    shot = view.render(lay)
    env = TabletopArmEnv(ArmEnvConfig(scene=cfg))
    obs = env.reset(lay)  # the objects settle on the table for 0.1 s
    for k, oid in enumerate(lay.object_ids):
        name = cfg.catalog.objects[oid].name
        drawn, physical = view.actors[oid], env.actors[oid]
        np.testing.assert_allclose(obs.object_poses[k, :3], drawn.get_pose().p, atol=1e-3, err_msg=name)
        np.testing.assert_allclose(np.abs(obs.object_poses[k, 3:] @ drawn.get_pose().q), 1.0, atol=1e-4, err_msg=name)
        box = np.array(drawn.find_component_by_type(sapien.render.RenderBodyComponent).compute_global_aabb_tight())
        seen = np.array(physical.find_component_by_type(sapien.render.RenderBodyComponent).compute_global_aabb_tight())
        hull = np.array(
            physical.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).compute_global_aabb_tight()
        )
        np.testing.assert_allclose(seen, box, atol=1e-3, err_msg=f"{name}: visual boxes differ")
        np.testing.assert_allclose(hull, box, atol=1e-3, err_msg=f"{name}: collision box is not where it is drawn")
    np.testing.assert_allclose(obs.boxes, shot.boxes, atol=1)  # and the camera sees them at the same pixels


def test_arm_env_builds_capsule_and_cone_with_collision_where_they_are_drawn(renderer):
    import sapien

    cfg = SceneConfig(catalog=shapes_catalog(), image_size=128)
    lay = sample_layout(cfg, scene_rng(5, 1))
    shot = SceneRenderer(cfg).render(lay)
    env = TabletopArmEnv(ArmEnvConfig(scene=cfg))
    obs = env.reset(lay)  # dynamic bodies settle for 0.1 s: a lying capsule and a cone on its base stay put
    kinds = {"box": "Box", "capsule": "Capsule", "cone": "ConvexMesh"}
    for k, oid in enumerate(lay.object_ids):
        spec = cfg.catalog.objects[oid]
        name = spec.name
        actor = env.actors[oid]
        shapes = actor.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).get_collision_shapes()
        assert [type(s).__name__ for s in shapes] == [f"PhysxCollisionShape{kinds[spec.shape]}"], name
        np.testing.assert_allclose(obs.object_poses[k, :3], lay.positions[k], atol=1e-3, err_msg=name)
        drawn = np.array(actor.find_component_by_type(sapien.render.RenderBodyComponent).compute_global_aabb_tight())
        hull = np.array(
            actor.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).compute_global_aabb_tight()
        )
        np.testing.assert_allclose(hull, drawn, atol=1e-3, err_msg=f"{name}: collision box is not where it is drawn")
    np.testing.assert_allclose(obs.boxes, shot.boxes, atol=1)
