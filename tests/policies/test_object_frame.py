import numpy as np
import pytest
import torch

from advae_hub.policies.object_frame import ObjectFrame
from advae_hub.robot import episodes as E


@pytest.fixture(scope="module")
def frame(arm_env):
    return ObjectFrame.of_env(arm_env.cfg)


def test_the_anchor_of_a_box_is_where_the_object_stands(pick_mini, frame):
    cols = pick_mini.lerobot.hf_dataset.with_format("numpy")[:]
    first = np.flatnonzero(np.asarray(cols["frame_index"]).reshape(-1) == 0)  # the arm is home: nothing hidden
    boxes = torch.as_tensor(np.asarray(cols["observation.boxes"])[first]).view(len(first), -1, 4)
    poses = np.asarray(cols["objects.pose"])[first].reshape(len(first), -1, 7)
    xy = frame.anchor(boxes.double(), 128.0).numpy()
    err = np.linalg.norm(xy - poses[..., :2], axis=-1)
    assert err.max() < 0.02 and np.median(err) < 0.01  # within an object's half-width, from one box


def test_object_frame_actions_invert_and_follow_the_object(arm_env, frame):
    layout, target, actions = E.sample_pick_task(arm_env, 5, 0, "left", expert=E.LOW_GRASP_EXPERT)
    joints = torch.as_tensor(np.stack(actions), dtype=torch.float64)[None]  # (1, T, 8)
    ee = frame.end_effector(joints)
    want = np.stack([arm_env.tool_target(a) for a in actions])
    np.testing.assert_allclose(ee[0, :, :3].numpy(), want[:, :3], atol=1e-5)
    anchor = torch.tensor([[0.01, 0.1]], dtype=torch.float64)
    obj = frame.to_object(ee, anchor)
    assert obj.abs().max() < 4  # about unit spread
    torch.testing.assert_close(frame.to_world(obj, anchor), ee)
    # The same object-frame actions with the object moved 5 cm: every target moves with it, nothing else does.
    moved = frame.to_world(obj, anchor + torch.tensor([[0.05, -0.03]], dtype=torch.float64))
    torch.testing.assert_close(
        moved[..., :2] - ee[..., :2], torch.tensor([0.05, -0.03], dtype=torch.float64).expand_as(ee[..., :2])
    )
    torch.testing.assert_close(moved[..., 2:], ee[..., 2:])
    again = ObjectFrame.from_dict(frame.to_dict())
    torch.testing.assert_close(again.end_effector(joints), ee)
