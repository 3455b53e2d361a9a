"""The compiled arm kinematics agree with MuJoCo's own (mj_kinematics, mj_jacSite)."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from admitdiff.sim import kernels
from admitdiff.sim.scene import build_model

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def model(robot_models):
    return build_model()


def test_fk_and_jacobian_match_mujoco(model):
    from admitdiff.sim.robot import Robot

    d = mujoco.MjData(model)
    r = Robot(model, d)
    rng = np.random.default_rng(0)
    jac = np.zeros((6, model.nv))
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        d.qpos[r.arm_qadr] = q
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_jacSite(model, d, jac[:3], jac[3:], r.site)
        pos, R, J = np.zeros(3), np.zeros((3, 3)), np.zeros((6, 6))
        c = r.chain
        kernels.fk_jac(q, c.body_pos, c.body_R, c.joint, c.axis, c.site_pos, c.site_R, pos, R, J)
        np.testing.assert_allclose(pos, d.site_xpos[r.site], atol=1e-12)
        np.testing.assert_allclose(R, d.site_xmat[r.site].reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(J, jac[:, r.arm_dadr], atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.3, 2.0, np.pi - 1e-6, np.pi])
def test_rotation_error_is_the_rotation_vector(angle):
    rng = np.random.default_rng(1)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = Rotation.random(random_state=2).as_matrix()
    Rd = Rotation.from_rotvec(angle * axis).as_matrix() @ R
    e = np.zeros(3)
    kernels.rot_err(Rd, R, e)
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(e, angle * axis, atol=1e-7)
    else:  # at pi the axis sign is arbitrary
        assert np.linalg.norm(e) == pytest.approx(angle, abs=1e-5)
        np.testing.assert_allclose(Rotation.from_rotvec(e).as_matrix() @ R, Rd, atol=1e-5)
