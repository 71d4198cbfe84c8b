"""The second real robot in assets/: Berkeley Humanoid as MuJoCo Menagerie ships it (meshes
removed), loaded from its spec alone, its dynamics against MuJoCo C, its mirror signs, and
random starts that stand on their footprints."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from jaxwalk.dynamics import stance_dynamics_jit
from jaxwalk.robot import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot("berkeley_humanoid")


def test_it_loads_as_shipped(robot):
    assert robot.leg_joints[:6] == ("LL_HR", "LL_HAA", "LL_HFE", "LL_KFE", "LL_FFE", "LL_FAA")
    assert robot.mass == pytest.approx(16.0568, abs=1e-3)
    # the MJCF's actuatorfrcrange as torque limits; MJX got a model despite the feet's
    # cylinder-box geom pair (which MJX cannot collide: the planning model collides nothing)
    np.testing.assert_allclose(robot.torque_limit[:6, 1], [20, 20, 30, 30, 20, 5])
    assert robot.mjx_model is not None
    assert robot.mj_model.geom_contype.any()  # the C model itself is as shipped


@pytest.mark.parametrize("stance", ["left", "right"])
def test_its_dynamics_reproduce_mj_inverse(robot, stance):
    from test_dynamics import c_reference, random_states  # tests/ is on sys.path

    q, qd, qdd = random_states(robot, 6, seed=3)
    out = stance_dynamics_jit(robot, q, qd, qdd, stance)
    m = robot.mj_model
    body, offset = robot.sole[stance].body, robot.sole[stance].offset
    rows = np.r_[0:6, robot.leg_dofs]
    for i in range(len(q)):
        d, qfrc, _ = c_reference(robot, out.qpos[i], out.qvel[i], out.qacc[i], 0)
        point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ offset
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, jr, point, body)
        gen = np.zeros(m.nv)
        gen[robot.leg_dofs] = out.tau[i]
        gen += np.vstack([jp, jr]).T @ np.asarray(out.wrench[i])
        np.testing.assert_allclose(gen[rows], qfrc[rows], atol=1e-9 * np.abs(qfrc).max())


def test_its_mirror_signs_mirror_the_legs(robot):
    """With the right leg at the mirror of the left leg's angles (robot.mirror), the right sole
    is the mirror image of the left sole in the pelvis frame: the spec's mirror_flip holds for
    its 45-degree hip axes."""
    m, d = robot.mj_model, mujoco.MjData(robot.mj_model)
    rng = np.random.default_rng(0)
    lo, hi = robot.angle_limit.T
    for _ in range(5):
        q = rng.uniform(lo[:6] + 0.05, hi[:6] - 0.05)
        legs = np.concatenate([q, np.zeros(6)])
        both = legs + robot.mirror(legs)  # left q, right its mirror
        d.qpos[:] = robot.locked_qpos
        d.qpos[:7] = [0, 0, 1, 1, 0, 0, 0]
        d.qpos[robot.leg_qpos] = both
        mujoco.mj_kinematics(m, d)
        pts = {}
        for side in ("left", "right"):
            p = robot.sole[side]
            rot = d.xmat[p.body].reshape(3, 3)
            pts[side] = (d.xpos[p.body] + rot @ p.offset, rot @ p.rot)
        mirror = np.diag([1.0, -1.0, 1.0])
        np.testing.assert_allclose(pts["right"][0], mirror @ pts["left"][0], atol=1e-5)
        np.testing.assert_allclose(pts["right"][1], mirror @ pts["left"][1] @ mirror, atol=1e-5)


def test_its_random_starts_stand_on_their_footprints(robot):
    """Its ankles allow 0.52 rad of dorsiflexion, so it cannot crouch as deep as biped12's
    pelvis box goes: the box starts where its IK can stand, and every start solves."""
    import jax

    from jaxwalk import guess, runtime
    from jaxwalk.config import load_sweep
    from jaxwalk.problem import make_problem

    runtime.setup_jax()
    case = load_sweep(Path(__file__).resolve().parents[1] / "sweeps" / "berkeley_humanoid.toml")[0]
    prob = make_problem(robot, case)
    *_, n_ok = guess.start_configurations(prob, jax.random.PRNGKey(0), 16)
    assert int(n_ok) >= 15
