"""Forward kinematics of the arm in torch, read from its URDF: joint targets to the tool centre point's pose for a
whole batch of action chunks at once, so a policy can learn in Cartesian space from joint-space demonstrations.

``ArmChain.from_urdf`` walks the joints from the root link to the tip link; the chain is plain numbers
(``to_dict`` / ``from_dict``), so a saved policy rebuilds it without the URDF. The environment's pinocchio model
(``TabletopArmEnv.tool_target``) is the reference it is tested against.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import torch


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


@dataclass(frozen=True)
class ArmChain:
    """Attributes:
    origins: one 4x4 parent-to-joint transform per joint of the chain (root to tip), as nested lists.
    axes: the rotation axis of each joint in its own frame, or None for a fixed joint.
    root_xyz / root_yaw: where the robot's root link stands in the world (m) and its turn about world z (rad).
    """

    origins: tuple
    axes: tuple
    root_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    root_yaw: float = 0.0

    @classmethod
    def from_urdf(
        cls, path: str | Path, tip: str = "panda_hand_tcp", root_xyz=(0.0, 0.0, 0.0), root_yaw: float = 0.0
    ) -> ArmChain:
        joints = {}
        for j in ET.parse(path).getroot().iter("joint"):
            origin = j.find("origin")
            xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            axis = j.find("axis")
            joints[j.find("child").get("link")] = (
                j.find("parent").get("link"),
                j.get("type"),
                xyz,
                rpy,
                [float(v) for v in axis.get("xyz").split()] if axis is not None else None,
            )
        if tip not in joints:
            raise ValueError(f"{path} has no joint leading to a link named {tip!r}")
        chain, link = [], tip
        while link in joints:
            parent, kind, xyz, rpy, axis = joints[link]
            if kind not in ("revolute", "continuous", "fixed"):
                raise ValueError(f"joint to {link!r} is {kind!r}: only revolute and fixed joints lie on an arm's chain")
            rot = _rpy_matrix(*rpy)
            origin = [[*rot[r], xyz[r]] for r in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
            chain.append((origin, None if kind == "fixed" else axis))
            link = parent
        chain.reverse()
        return cls(tuple(o for o, _ in chain), tuple(a for _, a in chain), tuple(root_xyz), float(root_yaw))

    @property
    def dof(self) -> int:
        return sum(a is not None for a in self.axes)

    def to_dict(self) -> dict:
        return {"origins": self.origins, "axes": self.axes, "root_xyz": self.root_xyz, "root_yaw": self.root_yaw}

    @classmethod
    def from_dict(cls, d: dict) -> ArmChain:
        to_tuple = lambda x: tuple(to_tuple(v) for v in x) if isinstance(x, list | tuple) else x  # noqa: E731
        return cls(to_tuple(d["origins"]), to_tuple(d["axes"]), tuple(d["root_xyz"]), float(d["root_yaw"]))

    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., dof) joint angles -> the tip's world position (..., 3) and rotation (..., 3, 3)."""
        if q.shape[-1] != self.dof:
            raise ValueError(f"the chain has {self.dof} joints, got joint vectors of {q.shape[-1]}")
        dtype, device = q.dtype, q.device
        c, s = math.cos(self.root_yaw), math.sin(self.root_yaw)
        t = torch.tensor(
            [
                [c, -s, 0.0, self.root_xyz[0]],
                [s, c, 0.0, self.root_xyz[1]],
                [0.0, 0.0, 1.0, self.root_xyz[2]],
                [0, 0, 0, 1],
            ],
            dtype=dtype,
            device=device,
        ).expand(*q.shape[:-1], 4, 4)
        k = 0
        for origin, axis in zip(self.origins, self.axes):
            t = t @ torch.tensor(origin, dtype=dtype, device=device)
            if axis is not None:
                t = t @ _axis_rotation(torch.tensor(axis, dtype=dtype, device=device), q[..., k])
                k += 1
        return t[..., :3, 3], t[..., :3, :3]


def _axis_rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) homogeneous rotations by ``angle`` (...) about the unit ``axis`` (3,) (Rodrigues)."""
    x, y, z = (axis / axis.norm()).unbind()
    c, s = angle.cos(), angle.sin()
    one = 1 - c
    zero, unit = torch.zeros_like(angle), torch.ones_like(angle)
    rows = [
        [c + x * x * one, x * y * one - z * s, x * z * one + y * s, zero],
        [y * x * one + z * s, c + y * y * one, y * z * one - x * s, zero],
        [z * x * one - y * s, z * y * one + x * s, c + z * z * one, zero],
        [zero, zero, zero, unit],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def top_down_yaw(rot: torch.Tensor) -> torch.Tensor:
    """The yaw of a top-down tool from its rotation (..., 3, 3): ``expert.top_down(yaw)`` maps the tool's y axis to
    (sin yaw, -cos yaw, 0), as ``TabletopArmEnv.tool_target`` reads it."""
    return torch.atan2(rot[..., 0, 1], -rot[..., 1, 1])
