"""A Franka Panda at the tabletop of the relation dataset, with physics: the same catalog objects (now
dynamic, with collision shapes), the same fixed camera, and joint-position control through PD drives. Lights,
table, camera and objects come from ``sim.scene``, the builder the renderer uses, so both place objects alike.

``TabletopArmEnv.reset(layout)`` places a layout's objects; ``step(action)`` applies an 8-d action (7 arm joint
targets in radians, then the gripper opening in metres, 0 closed to 0.04 open) for one control period and
returns an observation: the camera image, the robot state (9 joint positions), each object's pose and its
exact pixel box from the segmentation picture. ``step_ee(action)`` takes a 5-d end-effector action instead (tool
centre point x, y, z in metres, the top-down tool's yaw in radians, the gripper opening) and reaches it through
the arm's inverse kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..sim.layout import Layout, SceneConfig
from ..sim.renderer import mask_boxes
from ..sim.scene import Collision, add_camera, add_lights, build_object, build_table, import_sapien, new_scene
from .assets import panda_urdf

ARM_DOF = 7
ACTION_DIM = ARM_DOF + 1
STATE_DIM = ARM_DOF + 2
GRIPPER_OPEN = 0.04
EE_DIM = 5  # tool centre point x, y, z (m), top-down yaw (rad), gripper opening (m)
EE_NAMES = ("tcp_x", "tcp_y", "tcp_z", "tcp_yaw", "gripper")


@dataclass(frozen=True)
class ArmEnvConfig:
    """Attributes:
    scene: objects, layout sampler and camera (those of the relation dataset by default).
    image_size: camera image side (px) of the episodes.
    robot_base: Panda base position (m); it faces the table centre from behind the objects, opposite the camera.
    home_qpos: the 9 joint positions the arm starts from (7 arm + 2 fingers).
    control_hz / sim_hz: control frequency of actions and physics frequency.
    object_density: kg/m^3 of the objects; friction: their and the fingers' friction coefficient.
    """

    scene: SceneConfig = field(default_factory=lambda: SceneConfig(image_size=128))
    robot_base: tuple[float, float, float] = (0.55, 0.0, 0.0)
    home_qpos: tuple[float, ...] = (0.0, -0.3, 0.0, -2.3, 0.0, 2.0, 0.785, 0.04, 0.04)
    control_hz: int = 10
    sim_hz: int = 200
    object_density: float = 400.0
    friction: float = 1.5

    @property
    def image_size(self) -> int:
        return self.scene.image_size


@dataclass
class ArmObservation:
    image: np.ndarray  # (H, W, 3) uint8
    state: np.ndarray  # (9,) float32 joint positions
    tcp: np.ndarray  # (7,) float32 tool-centre-point pose: xyz + quaternion wxyz
    object_poses: np.ndarray  # (N, 7) float32, layout order (reference first)
    boxes: np.ndarray  # (N, 4) float32 pixel boxes of the visible masks, -1 where hidden


class TabletopArmEnv:
    """One physics scene per instance. Rendering shares the process-wide SAPIEN renderer context."""

    def __init__(self, cfg: ArmEnvConfig | None = None):
        self.cfg = cfg = cfg or ArmEnvConfig()
        cfg.scene.validate()
        sapien = self._sapien = import_sapien()
        self.scene = new_scene(timestep=1.0 / cfg.sim_hz)
        add_lights(self.scene)
        self._material = sapien.physx.PhysxMaterial(cfg.friction, cfg.friction, 0.0)
        build_table(self.scene, collision=Collision(self._material))
        self.robot = self._load_robot()
        self.joints = self.robot.get_active_joints()
        self.links = {link.name: link for link in self.robot.get_links()}
        self.tcp_link = self.links["panda_hand_tcp"]
        self.pinocchio = self.robot.create_pinocchio_model()
        self._tcp_index = [link.name for link in self.robot.get_links()].index("panda_hand_tcp")
        objects = Collision(self._material, cfg.object_density)
        self.actors = [
            build_object(self.scene, spec, collision=objects, dynamic=True) for spec in cfg.scene.catalog.objects
        ]
        self._park_all()
        self.camera = add_camera(self.scene, cfg.scene.camera, cfg.image_size, shader="minimal")
        self._ids = np.array([a.per_scene_id for a in self.actors], dtype=np.int64)
        self.layout: Layout | None = None

    # ---- construction ---------------------------------------------------------------------------------
    def _load_robot(self):
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = True
        robot = loader.load(str(panda_urdf()))
        sapien = self._sapien
        # Facing -x: the arm reaches toward the camera over the objects.
        robot.set_root_pose(sapien.Pose(list(self.cfg.robot_base), [0.0, 0.0, 0.0, 1.0]))
        for k, j in enumerate(robot.get_active_joints()):
            if k < ARM_DOF:
                j.set_drive_properties(stiffness=2000.0, damping=200.0, force_limit=200.0)
            else:
                j.set_drive_properties(stiffness=2000.0, damping=100.0, force_limit=60.0)
        for link in robot.get_links():
            for shape in link.get_collision_shapes():
                shape.set_physical_material(self._material)
        return robot

    def _park_all(self) -> None:
        for k, a in enumerate(self.actors):  # far from the table, spaced so parked objects never touch
            a.set_pose(self._sapien.Pose([5.0 + 0.5 * k, 5.0, 0.1]))
            self._still(a)

    def _still(self, actor) -> None:
        body = actor.find_component_by_type(self._sapien.physx.PhysxRigidDynamicComponent)
        body.set_linear_velocity([0, 0, 0])
        body.set_angular_velocity([0, 0, 0])

    # ---- episode API ----------------------------------------------------------------------------------
    def reset(self, layout: Layout) -> ArmObservation:
        sapien = self._sapien
        self.layout = layout
        self._park_all()
        quats = layout.quaternions()
        for k, oid in enumerate(layout.object_ids):
            a = self.actors[int(oid)]
            a.set_pose(sapien.Pose(list(layout.positions[k]), list(quats[k])))
            self._still(a)
        q = np.asarray(self.cfg.home_qpos, dtype=np.float64)
        self.robot.set_qpos(q)
        self.robot.set_qvel(np.zeros_like(q))
        self._targets = q.copy()
        for j, t in zip(self.joints, q):
            j.set_drive_target(float(t))
        for _ in range(self.cfg.sim_hz // 10):  # let objects settle on the table
            self._substep()
        return self.observe()

    def step(self, action: np.ndarray) -> ArmObservation:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action must be {ACTION_DIM} finite numbers (7 joint targets, gripper opening), got {action}"
            )
        grip = float(np.clip(action[ARM_DOF], 0.0, GRIPPER_OPEN))
        targets = np.concatenate([action[:ARM_DOF], [grip, grip]])
        self._targets = targets
        for j, t in zip(self.joints, targets):
            j.set_drive_target(float(t))
        for _ in range(self.cfg.sim_hz // self.cfg.control_hz):
            self._substep()
        return self.observe()

    def _substep(self) -> None:
        # Gravity and Coriolis compensation, as a torque-controlled Panda does internally.
        self.robot.set_qf(self.robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
        self.scene.step()

    def observe(self) -> ArmObservation:
        layout = self.layout
        self.scene.update_render()
        self.camera.take_picture()
        rgba = self.camera.get_picture("Color")
        seg = self.camera.get_picture("PositionSegmentation")[..., 3]
        image = np.clip(rgba[..., :3] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        ids = self._ids[layout.object_ids].astype(seg.dtype)
        boxes, _ = mask_boxes(seg[None, :, :] == ids[:, None, None])
        poses = np.stack([_pose7(self.actors[int(o)].get_pose()) for o in layout.object_ids]).astype(np.float32)
        return ArmObservation(
            image,
            self.robot.get_qpos().astype(np.float32),
            _pose7(self.tcp_link.get_entity_pose()).astype(np.float32),
            poses,
            boxes,
        )

    def tool_target(self, action: np.ndarray) -> np.ndarray:
        """The end-effector action (``EE_DIM``: x, y, z, yaw, gripper) that a joint action (``ACTION_DIM``) commands:
        the forward kinematics of its 7 joint targets. A top-down tool's yaw is read from where its fingers' closing
        axis points; the expert's tool always points down, so position and yaw say everything about its pose."""
        action = np.asarray(action, dtype=np.float64)
        q = np.concatenate([action[:ARM_DOF], [action[ARM_DOF]] * 2])
        self.pinocchio.compute_forward_kinematics(q)
        pose = self.robot.get_root_pose() * self.pinocchio.get_link_pose(self._tcp_index)
        rot = _quat_to_matrix(pose.q)
        yaw = float(np.arctan2(rot[0, 1], -rot[1, 1]))  # top_down(yaw) maps the tool's y axis to (sin, -cos, 0)
        return np.array([*pose.p, yaw, action[ARM_DOF]], dtype=np.float32)

    def joint_action(self, ee_action: np.ndarray) -> np.ndarray:
        """The joint action (``ACTION_DIM``) that reaches an end-effector action (``EE_DIM``), solved by inverse
        kinematics from the current joint targets. Where no exact solution exists (a target out of reach) the
        solver's closest configuration is used: a policy's slightly-off target moves the arm as near as it can
        instead of ending the episode."""
        from .expert import top_down

        ee_action = np.asarray(ee_action, dtype=np.float64)
        if ee_action.shape != (EE_DIM,) or not np.all(np.isfinite(ee_action)):
            raise ValueError(f"an end-effector action is {EE_DIM} finite numbers {EE_NAMES}, got {ee_action}")
        local = self.robot.get_root_pose().inv() * self._sapien.Pose(
            list(ee_action[:3]), list(top_down(float(ee_action[3])))
        )
        q, _, _ = self.pinocchio.compute_inverse_kinematics(
            self._tcp_index,
            local,
            initial_qpos=self._targets,
            active_qmask=[1] * ARM_DOF + [0, 0],
            max_iterations=100,
        )
        return np.concatenate([np.asarray(q[:ARM_DOF], dtype=np.float64), ee_action[4:5]])

    def step_ee(self, ee_action: np.ndarray) -> ArmObservation:
        """``step`` with an end-effector action (see ``joint_action``)."""
        return self.step(self.joint_action(ee_action))

    def solve_ik(self, position, quaternion_wxyz, initial_qpos) -> np.ndarray:
        """Arm joint targets (7,) that put the tool centre point at a world pose; raises if unreachable."""
        sapien = self._sapien
        root = self.robot.get_root_pose()
        local = root.inv() * sapien.Pose(list(position), list(quaternion_wxyz))
        q, ok, err = self.pinocchio.compute_inverse_kinematics(
            self._tcp_index,
            local,
            initial_qpos=np.asarray(initial_qpos, dtype=np.float64),
            active_qmask=[1] * ARM_DOF + [0, 0],
            max_iterations=300,
        )
        if not ok:
            raise ValueError(
                f"no inverse-kinematics solution for a tool pose at {np.round(position, 3)} (error {np.linalg.norm(err):.3g})"
            )
        return np.asarray(q[:ARM_DOF], dtype=np.float64)


def _quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pose7(pose) -> np.ndarray:
    return np.concatenate([pose.p, pose.q])
