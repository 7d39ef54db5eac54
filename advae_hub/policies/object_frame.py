"""Actions in the frame of the selected object: what a relation policy predicts when it acts relative to the
object it picked instead of regressing joint targets.

The object's place is its pixel box's centre carried along the calibrated camera's ray onto a horizontal plane
at about an object's mid-height (``CameraConfig.unproject_to_plane``). Demonstrated joint targets become
end-effector targets by the arm's forward kinematics (``robot.kinematics.ArmChain``), and those become, per
action, (x, y) relative to the object, absolute height, top-down yaw and gripper opening, each scaled to about
unit spread. The policy's predictions go back the same way to world end-effector targets, which the environment
reaches through inverse kinematics (``TabletopArmEnv.step_ee``). CLIPort and Transporter Networks reach novel
objects by acting in the frame of the picked location for the same reason: the grasp is then the same motion
wherever the object stands, whatever it looks like.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..robot.kinematics import ArmChain, top_down_yaw
from ..sim.camera import CameraConfig

# Scales of the object-frame action: (dx, dy, z) in units of 10 cm about a 10 cm height, yaw in radians and the
# gripper opening about half open, in units of half its range.
POSITION_SCALE = 0.1
HEIGHT_CENTRE = 0.1
GRIPPER_CENTRE = GRIPPER_SCALE = 0.02


@dataclass(frozen=True)
class ObjectFrame:
    """Attributes:
    chain: the arm's kinematic chain (root placed as in the environment).
    camera: the calibrated camera the boxes are measured in.
    plane_z: height (m) of the plane a box centre's ray is carried onto (about an object's mid-height).
    """

    chain: ArmChain
    camera: CameraConfig
    plane_z: float = 0.02

    def anchor(self, boxes: torch.Tensor, image_size: float) -> torch.Tensor:
        """(..., 4) pixel boxes -> (..., 2) world (x, y) where their centres' camera rays meet ``plane_z``."""
        cam = self.camera
        dtype, device = boxes.dtype, boxes.device
        rot = torch.as_tensor(cam.rotation(), dtype=dtype, device=device)
        eye = torch.as_tensor(cam.eye, dtype=dtype, device=device)
        f = (image_size / 2) / math.tan(math.radians(cam.fovy_deg) / 2)
        c = image_size / 2
        u, v = (boxes[..., 0] + boxes[..., 2]) / 2, (boxes[..., 1] + boxes[..., 3]) / 2
        ray = torch.stack([torch.ones_like(u), (c - u) / f, (c - v) / f], dim=-1) @ rot.T
        t = (self.plane_z - eye[2]) / ray[..., 2]
        return (eye + t[..., None] * ray)[..., :2]

    def end_effector(self, joint_actions: torch.Tensor) -> torch.Tensor:
        """(..., 8) joint actions (7 joint targets, gripper) -> (..., 5) world end-effector targets (x, y, z, yaw,
        gripper): what ``TabletopArmEnv.tool_target`` gives, batched in torch."""
        pos, rot = self.chain.forward(joint_actions[..., : self.chain.dof])
        return torch.cat([pos, top_down_yaw(rot)[..., None], joint_actions[..., self.chain.dof :]], dim=-1)

    def to_object(self, ee: torch.Tensor, anchor: torch.Tensor) -> torch.Tensor:
        """(..., T, 5) world end-effector targets and (..., 2) anchors -> the scaled object-frame actions."""
        xy = (ee[..., :2] - anchor[..., None, :]) / POSITION_SCALE
        z = (ee[..., 2:3] - HEIGHT_CENTRE) / POSITION_SCALE
        return torch.cat([xy, z, ee[..., 3:4], (ee[..., 4:5] - GRIPPER_CENTRE) / GRIPPER_SCALE], dim=-1)

    def to_world(self, actions: torch.Tensor, anchor: torch.Tensor) -> torch.Tensor:
        """The inverse of ``to_object``: (..., T, 5) object-frame actions -> world end-effector targets."""
        xy = actions[..., :2] * POSITION_SCALE + anchor[..., None, :]
        z = actions[..., 2:3] * POSITION_SCALE + HEIGHT_CENTRE
        return torch.cat([xy, z, actions[..., 3:4], actions[..., 4:5] * GRIPPER_SCALE + GRIPPER_CENTRE], dim=-1)

    def to_dict(self) -> dict:
        cam = self.camera
        return {
            "chain": self.chain.to_dict(),
            "camera": {"eye": cam.eye, "target": cam.target, "fovy_deg": cam.fovy_deg},
            "plane_z": self.plane_z,
        }

    @classmethod
    def from_dict(cls, d: dict) -> ObjectFrame:
        cam = d["camera"]
        return cls(
            ArmChain.from_dict(d["chain"]),
            CameraConfig(eye=tuple(cam["eye"]), target=tuple(cam["target"]), fovy_deg=float(cam["fovy_deg"])),
            float(d["plane_z"]),
        )

    @classmethod
    def of_env(cls, env_cfg=None, plane_z: float = 0.02) -> ObjectFrame:
        """The frame of the arm scene ``env_cfg`` (``ArmEnvConfig``; the default scene when None): its robot's chain
        placed where the scene stands it, facing the table, and its camera."""
        from ..robot.assets import panda_urdf
        from ..robot.env import ArmEnvConfig

        env_cfg = env_cfg or ArmEnvConfig()
        chain = ArmChain.from_urdf(panda_urdf(), root_xyz=env_cfg.robot_base, root_yaw=math.pi)
        return cls(chain, env_cfg.scene.camera, plane_z)
