"""The held-out pick tasks of the arm scene as a Gymnasium env and a LeRobot env type, ``advae_tabletop``.

``lerobot-eval --env.type=advae_tabletop --policy.path=...`` then measures any LeRobot policy trained on the
recorded episode datasets on the tasks ``advae_hub.policies.evaluation`` uses:

- ``reset(seed=i)`` sets up the ``i``-th held-out task of (``condition``, ``split``, ``layout_seed``)
  (``robot.episodes.held_out_task``); ``reset()`` without a seed the next one. ``lerobot-eval`` seeds its
  episode ``k`` with ``--seed`` + k, so ``--seed=0`` evaluates exactly the layouts of ``evaluate_policy``.
- Observations carry the recorded datasets' features under LeRobot's env keys: ``pixels/front`` (uint8 HWC)
  becomes ``observation.images.front``, ``agent_pos`` ``observation.state`` (9 joint positions) and
  ``boxes`` ``observation.boxes``; the instruction is the env's ``task_description``. Actions are the
  datasets' 8 numbers (7 joint targets, gripper opening), or 5 end-effector numbers (tool centre point x, y, z,
  top-down yaw, gripper opening; ``TabletopArmEnv.step_ee``) from a policy that acts in Cartesian space: the
  length of the action says which.
- Success is decided as ``evaluate_policy`` decides it: after ``episode_length`` control steps (no early
  end), the instructed object and no other has risen 5 cm. It is reported as ``info["is_success"]`` on that
  last step, with reward 1.0 for a success and 0.0 otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from ..sim.layout import RELATIONS, SceneConfig
from .env import ACTION_DIM, ARM_DOF, EE_DIM, GRIPPER_OPEN, STATE_DIM, ArmEnvConfig, TabletopArmEnv
from .episodes import check_held_out, held_out_task, task_string
from .expert import lifted_objects, picked_only

GYM_NAMESPACE = "advae_hub"
TASK = "TabletopPick-v0"
CAMERA = "front"


class TabletopPickEnv(gym.Env):
    """One SAPIEN arm scene; each episode a held-out "pick up the object to the <relation> of the green cube"."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        condition: int = 0,
        split: str = "unseen",
        layout_seed: int = 1000,
        relations=RELATIONS,
        episode_length: int = 50,
        image_size: int = 128,
        control_hz: int = 10,
        render_mode: str = "rgb_array",
    ):
        check_held_out(condition, split, relations)
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        if render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.condition, self.split, self.layout_seed = condition, split, layout_seed
        self.relations, self.episode_length, self.render_mode = tuple(relations), episode_length, render_mode
        self.arm = TabletopArmEnv(ArmEnvConfig(scene=SceneConfig(image_size=image_size), control_hz=control_hz))
        self.metadata = {**self.metadata, "render_fps": control_hz}
        n, s = self.arm.cfg.scene.n_objects, image_size
        q = self.arm.robot.get_qlimits().astype(np.float32)  # (9, 2): 7 arm joints, 2 fingers
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Dict({CAMERA: gym.spaces.Box(0, 255, (s, s, 3), np.uint8)}),
                "agent_pos": gym.spaces.Box(q[:, 0], q[:, 1], (STATE_DIM,), np.float32),
                "boxes": gym.spaces.Box(-1.0, float(s), (n * 4,), np.float32),
            }
        )
        low = np.append(q[:ARM_DOF, 0], 0.0).astype(np.float32)
        high = np.append(q[:ARM_DOF, 1], GRIPPER_OPEN).astype(np.float32)
        self.action_space = gym.spaces.Box(low, high, (ACTION_DIM,), np.float32)
        self._next_index = 0
        self.task = self.task_description = ""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.index = self._next_index if seed is None else int(seed)
        self._next_index = self.index + 1
        self.held_out = held_out_task(
            self.arm, self.condition, self.split, self.index, self.layout_seed, self.relations
        )
        self.task = self.task_description = task_string(self.held_out.relation)
        self._obs = self.arm.reset(self.held_out.layout)
        self._z0 = self._obs.object_poses[:, 2].copy()
        self._steps = 0
        return self._observation(), {"is_success": False, "task_index": self.index, "target": self.held_out.target}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        self._obs = self.arm.step_ee(action) if action.shape == (EE_DIM,) else self.arm.step(action)
        self._steps += 1
        truncated = self._steps >= self.episode_length
        success = truncated and picked_only(lifted_objects(self.arm, self._z0), self.held_out.target)
        return self._observation(), float(success), False, truncated, {"is_success": success}

    def render(self) -> np.ndarray:
        return self._obs.image

    def _observation(self) -> dict:
        o = self._obs
        return {"pixels": {CAMERA: o.image}, "agent_pos": o.state, "boxes": o.boxes.reshape(-1).astype(np.float32)}


if f"{GYM_NAMESPACE}/{TASK}" not in gym.registry:
    gym.register(f"{GYM_NAMESPACE}/{TASK}", entry_point=f"{__name__}:TabletopPickEnv")


@EnvConfig.register_subclass("advae_tabletop")
@dataclass
class TabletopPickEnvConfig(EnvConfig):
    """``--env.type=advae_tabletop``. condition / split / layout_seed / relations choose the held-out tasks
    (as ``PolicyEvalConfig`` does), episode_length the control steps per episode (``max_steps`` there),
    image_size and fps the camera side and control frequency of the recorded datasets (128 px, 10 Hz)."""

    task: str | None = TASK
    fps: int = 10
    episode_length: int = 50
    condition: int = 0
    split: str = "unseen"
    layout_seed: int = 1000
    relations: list[str] = field(default_factory=lambda: list(RELATIONS))
    image_size: int = 128
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            f"pixels/{CAMERA}": f"{OBS_IMAGES}.{CAMERA}",
            "boxes": "observation.boxes",
        }
    )

    def __post_init__(self):
        check_held_out(self.condition, self.split, self.relations)
        sim_hz = ArmEnvConfig.sim_hz
        if self.fps < 1 or sim_hz % self.fps:
            raise ValueError(
                f"fps must divide the physics rate of {sim_hz} Hz (the recorded datasets use 10), got {self.fps}"
            )
        n = SceneConfig().n_objects
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            f"pixels/{CAMERA}": PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)),
            "boxes": PolicyFeature(type=FeatureType.STATE, shape=(n * 4,)),
        }

    @property
    def package_name(self) -> str:  # imported by lerobot when the gym id is not registered yet
        return __name__

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "condition": self.condition,
            "split": self.split,
            "layout_seed": self.layout_seed,
            "relations": tuple(self.relations),
            "episode_length": self.episode_length,
            "image_size": self.image_size,
            "control_hz": self.fps,
            "max_episode_steps": self.episode_length,
        }
