"""Stance kinematics: whole-model state, and periodicity of the mirrored gait on that state."""

import mujoco
import numpy as np

from jaxwalk import spline
from jaxwalk.kinematics import stance_kinematics


def body_states(robot, qpos, qvel):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    out = {}
    for b in range(1, m.nbody):
        v = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, v, 0)
        out[m.body(b).name] = (d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy(), v[:3], v[3:])
    return out


def test_periodic_gait_is_periodic_on_the_whole_model_state(biped):
    n, tf = 12, 0.8
    rng = np.random.default_rng(0)
    lo, hi = biped.angle_limit.T
    free = rng.uniform(lo + 0.1, hi - 0.1, size=(spline.n_free(n), 12)).T * 0.5
    ctrl = spline.periodic_ctrl(free, biped.mirror_index, biped.mirror_sign)
    q, qd, qdd = (np.asarray(x) for x in spline.evaluate_at(ctrl, [0.0, tf], tf))
    start = stance_kinematics(biped, q[0], qd[0], qdd[0], "left")
    # At t_f the support changes: the next step stands on the right sole.
    end = stance_kinematics(biped, q[1], qd[1], qdd[1], "right")
    a = body_states(biped, start.qpos, start.qvel)
    b = body_states(biped, end.qpos, end.qvel)
    reflect = np.diag([1.0, -1.0, 1.0])
    for name, (x, r, w, v) in a.items():
        other = name.replace("left", "@").replace("right", "left").replace("@", "right")
        x2, r2, w2, v2 = b[other]
        np.testing.assert_allclose(reflect @ x, x2, atol=1e-12)
        np.testing.assert_allclose(reflect @ r @ reflect, r2, atol=1e-12)
        np.testing.assert_allclose(reflect @ v, v2, atol=1e-12)
        np.testing.assert_allclose(-(reflect @ w), w2, atol=1e-12)  # a pseudovector
    np.testing.assert_allclose(reflect @ np.asarray(start.com), end.com, atol=1e-12)


def test_whole_model_state_layout(biped):
    q = np.zeros((4, 12))
    q[:, [3, 9]] = 0.4
    q[:, [2, 8, 4, 10]] = -0.2
    k = stance_kinematics(biped, q, q * 0, q * 0, "left")
    assert k.qpos.shape == (4, 19) and k.qvel.shape == (4, 18) and k.qacc.shape == (4, 18)
    np.testing.assert_allclose(k.qpos[:, 3:7], [[1, 0, 0, 0]] * 4, atol=1e-12)
    np.testing.assert_allclose(k.qpos[:, 7:], q)
    # symmetric bent-knee stance: the pelvis is 0.09 m to the right of the left sole, at the height
    # the keyframe 'stand' gives
    np.testing.assert_allclose(k.qpos[0, :3], [0, -0.09, 0.1 + 0.8 * np.cos(0.2)], atol=1e-12)
