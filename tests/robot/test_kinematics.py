import numpy as np
import pytest
import torch

from advae_hub.robot.assets import panda_urdf
from advae_hub.robot.env import ARM_DOF
from advae_hub.robot.kinematics import ArmChain, top_down_yaw


@pytest.fixture(scope="module")
def chain(arm_env):
    return ArmChain.from_urdf(panda_urdf(), root_xyz=arm_env.cfg.robot_base, root_yaw=np.pi)


def test_torch_forward_kinematics_matches_the_simulators(arm_env, chain):
    rng = np.random.default_rng(0)
    home = np.asarray(arm_env.cfg.home_qpos[:ARM_DOF])
    qs = home + rng.uniform(-0.4, 0.4, size=(16, ARM_DOF))
    pos, rot = chain.forward(torch.as_tensor(qs, dtype=torch.float64))
    yaw = top_down_yaw(rot)
    for k, q in enumerate(qs):
        ee = arm_env.tool_target(np.concatenate([q, [0.04]]))
        np.testing.assert_allclose(pos[k].numpy(), ee[:3], atol=1e-5)
        assert abs(np.angle(np.exp(1j * (yaw[k].item() - ee[3])))) < 1e-4
    again = ArmChain.from_dict(chain.to_dict())  # a saved policy rebuilds the chain without the URDF
    torch.testing.assert_close(again.forward(torch.as_tensor(qs[:2]))[0], pos[:2])
    with pytest.raises(ValueError, match="7 joints"):
        chain.forward(torch.zeros(3, 6))
    with pytest.raises(ValueError, match="no joint leading"):
        ArmChain.from_urdf(panda_urdf(), tip="no_such_link")
