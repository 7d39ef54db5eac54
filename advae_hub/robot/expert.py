"""Scripted experts: inverse kinematics through waypoints.

``PickExpert`` carries out "pick up the object to the <relation> of the green cube": reach above the target,
descend with the fingers across its narrow side, close, lift. ``WanderExpert`` makes undirected interaction:
it pushes random objects along random directions without a goal (the paper's k-NN data had such an arm).
Both yield one 8-d action per control step.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .env import ARM_DOF, GRIPPER_OPEN, TabletopArmEnv


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def top_down(yaw: float) -> np.ndarray:
    """Tool orientation pointing down, fingers closing along the world direction at ``yaw`` + 90 degrees."""
    return _quat_mul([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], [0.0, 1.0, 0.0, 0.0])


def grasp_yaw(spec, object_yaw: float, canonical: bool = False) -> float:
    """Close across the object's narrow horizontal side (boxes, lying capsules); round objects take any yaw, keep 0.

    ``canonical``: of the yaws that grasp the object equally well (a parallel gripper is symmetric under a
    half turn, a square box under a quarter turn too), take the one nearest the home pose's, so the wrist
    turns at most 90 (45 for squares) degrees instead of anywhere in a full turn. A policy then has one
    wrist angle per object pose to imitate instead of a jump of half a turn between near-identical poses.
    """
    if spec.shape == "capsule":  # lying along its x axis: close across it, as across a long box
        yaw = object_yaw
    elif spec.shape != "box":
        return 0.0
    else:
        yaw = object_yaw if spec.size[0] > spec.size[1] else object_yaw + np.pi / 2  # close along the short side
    if not canonical:
        return yaw
    period = np.pi / 2 if spec.shape == "box" and np.isclose(spec.size[0], spec.size[1]) else np.pi
    return float((yaw + period / 2) % period - period / 2)


@dataclass(frozen=True)
class PickConfig:
    """Attributes: heights (m) above the object centre, control steps per motion segment, and whether the
    grasp yaw is canonical (see ``grasp_yaw``; the v1.0 episode datasets were recorded without).

    grasp_height: close the fingers this high above the table (m) instead of at the object centre plus
        ``grasp_depth``. Low grasps hold every catalog object at its widest, steepest-walled part: at the centre
        the pink half-sphere's dome slips out of the fingers (expert 11-12 / 16 on held-aside layouts, 8 / 16
        with the grasp 1.2 cm off), at 6 mm above the table 16 / 16 for every object, also 1.2 cm off (README).
        One height for every object also makes the grasp the same motion whatever the object: a policy only
        has to read where it is. The v1.3 episode datasets use 0.006.
    hold_steps: after the lift, hold the object still with the gripper closed for this many steps. A policy
        rolled out for longer than the demonstrations has never seen what to do once the object is up: without
        a hold it drifts and opens the gripper (reports/policy-study). 14 makes a pick 50 steps long, the
        policy study's rollout length.
    """

    approach_height: float = 0.10
    grasp_depth: float = 0.0
    lift_height: float = 0.15
    move_steps: int = 12
    descend_steps: int = 8
    close_steps: int = 6
    lift_steps: int = 10
    canonical_yaw: bool = False
    grasp_height: float | None = None
    hold_steps: int = 0


class PickExpert:
    def __init__(self, env: TabletopArmEnv, cfg: PickConfig | None = None):
        self.env, self.cfg = env, cfg or PickConfig()

    def plan(self, target: int) -> list[np.ndarray]:
        """All actions, solved before the first step: raises ValueError when a waypoint is out of reach."""
        return list(self.actions(target))

    def actions(self, target: int) -> Iterator[np.ndarray]:
        """Actions that pick the layout's object ``target`` (index into the layout, 1.. for non-reference)."""
        env, c = self.env, self.cfg
        layout = env.layout
        spec = env.cfg.scene.catalog.objects[int(layout.object_ids[target])]
        pos = layout.positions[target]
        q_tool = top_down(grasp_yaw(spec, float(layout.yaws[target]), c.canonical_yaw))
        q = env.robot.get_qpos().astype(np.float64)
        above = env.solve_ik(pos + [0, 0, c.approach_height], q_tool, q)
        grasp_at = pos + [0, 0, c.grasp_depth] if c.grasp_height is None else np.array([pos[0], pos[1], c.grasp_height])
        grasp = env.solve_ik(grasp_at, q_tool, np.concatenate([above, q[ARM_DOF:]]))
        lift = env.solve_ik(pos + [0, 0, c.lift_height], q_tool, np.concatenate([grasp, q[ARM_DOF:]]))
        yield from _segment(q[:ARM_DOF], above, GRIPPER_OPEN, c.move_steps)
        yield from _segment(above, grasp, GRIPPER_OPEN, c.descend_steps)
        yield from _segment(grasp, grasp, 0.0, c.close_steps)
        yield from _segment(grasp, lift, 0.0, c.lift_steps)
        yield from _segment(lift, lift, 0.0, c.hold_steps)


class WanderExpert:
    """Undirected interaction: approach a random object from a random side at table height and push it."""

    def __init__(self, env: TabletopArmEnv, rng: np.random.Generator, pushes: int = 2, push_length: float = 0.06):
        self.env, self.rng, self.pushes, self.push_length = env, rng, pushes, push_length

    def actions(self) -> Iterator[np.ndarray]:
        env, rng = self.env, self.rng
        q = env.robot.get_qpos().astype(np.float64)[:ARM_DOF]
        full = lambda a: np.concatenate([a, [GRIPPER_OPEN, GRIPPER_OPEN]])  # noqa: E731
        for _ in range(self.pushes):
            k = int(rng.integers(0, len(env.layout.object_ids)))
            pos = env.observe().object_poses[k, :3].astype(np.float64)
            d = rng.uniform(0, 2 * np.pi)
            u = np.array([np.cos(d), np.sin(d), 0.0])
            tool = top_down(d)
            start = pos - 0.05 * u + [0, 0, 0.01]
            try:
                hover = env.solve_ik(start + [0, 0, 0.08], tool, full(q))
                low = env.solve_ik(start, tool, full(hover))
                end = env.solve_ik(start + (0.05 + self.push_length) * u, tool, full(low))
                up = env.solve_ik(start + (0.05 + self.push_length) * u + [0, 0, 0.08], tool, full(end))
            except ValueError:
                continue  # out of reach: try another object and direction
            for a, b, n in ((q, hover, 10), (hover, low, 6), (low, end, 8), (end, up, 5)):
                yield from _segment(a, b, 0.0, n)
            q = up


def _segment(a: np.ndarray, b: np.ndarray, grip: float, steps: int) -> Iterator[np.ndarray]:
    for t in np.linspace(0, 1, steps + 1)[1:]:
        yield np.concatenate([(1 - t) * a + t * b, [grip]]).astype(np.float32)


LIFT_RISE = 0.05  # m above its start: an object this high is lifted


def lifted_objects(env: TabletopArmEnv, start_z: np.ndarray, min_rise: float = LIFT_RISE) -> np.ndarray:
    """Indices (into the layout) of objects now at least ``min_rise`` above where they started."""
    z = env.observe().object_poses[:, 2]
    return np.flatnonzero(z - start_z >= min_rise)


def picked_only(lifted, target: int) -> bool:
    """The success rule of a pick instruction: the instructed object, and no other, was lifted."""
    return bool(target >= 0 and [int(i) for i in lifted] == [int(target)])
