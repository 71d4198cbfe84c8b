"""The second real robot in assets/: Berkeley Humanoid as MuJoCo Menagerie ships it (meshes
removed), loaded from its spec alone, its dynamics against MuJoCo C, its mirror signs, and
random starts that stand on their footprints."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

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
    from test_dynamics import c_reference, dynamics_op_by_op, random_states  # tests/ on sys.path

    q, qd, qdd = random_states(robot, 6, seed=3)
    out = dynamics_op_by_op(robot, q, qd, qdd, stance)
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


def test_its_planned_torques_overcome_the_joint_friction_mujoco_simulates(robot):
    """Its MJCF gives the leg joints frictionloss (0.1-1 N m), a constraint force that mj_inverse
    leaves out. The planned torques hold it: applied in MuJoCo's forward dynamics with that
    friction on (contacts off, the planned contact wrench applied at the stance sole), they give
    back the planned accelerations; without the friction term they do not."""
    from test_dynamics import dynamics_op_by_op, random_states  # tests/ is on sys.path

    from jaxwalk.dynamics import joint_friction

    assert robot.joint_friction.max() == pytest.approx(1.0)
    q, qd, qdd = random_states(robot, 4, seed=5)
    qd = np.where(np.abs(qd) < 0.3, 0.3 * np.sign(qd + 1e-12), qd)  # every joint sliding
    out = dynamics_op_by_op(robot, q, qd, qdd, "left")
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT  # the wrench stands in for it
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION  # its servos: torques applied
    d = mujoco.MjData(m)
    pt = robot.sole["left"]
    for i in range(len(q)):
        misses = []
        for tau in (out.tau[i], out.tau[i] - joint_friction(robot, qd[i])):
            d.qpos[:], d.qvel[:] = out.qpos[i], out.qvel[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            x = d.xpos[pt.body] + d.xmat[pt.body].reshape(3, 3) @ pt.offset
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jp, jr, x, pt.body)
            d.qfrc_applied[:] = np.vstack([jp, jr]).T @ np.asarray(out.wrench[i])
            d.qfrc_applied[robot.leg_dofs] += np.asarray(tau)
            mujoco.mj_forward(m, d)
            misses.append(np.abs(d.qacc[robot.leg_dofs] - qdd[i]).max())
        assert misses[0] < 1e-6 * np.abs(qdd[i]).max(), misses
        assert misses[1] > 1.0, misses  # 0.1-1 N m missing: accelerations off by rad/s^2


def test_its_committed_optimum_walks_at_a_steady_cost_near_the_plan(robot):
    """The best step of results/berkeley as run at commit cbba243 (2.99 J, kept as
    tests/data/berkeley_optimum.npz; the rerun's best, 2.97 J, came from another start) in
    closed loop (nominal model, its gains from results/bench/berkeley_stabiliser/). Without the
    footstep correction it walks 12 of 12 steps and every step after the first costs about the
    same (the first starts on the plan's own state); with the correction its lateral sway grows
    from step to step (measured: it fell in the 11th step), which is why results/berkeley walks
    without it. With a short ZMP blend at the support change each step executes close to the
    plan."""
    from dataclasses import replace

    from jaxwalk import io
    from jaxwalk.simulate import Gains, Reference, SimSettings, simulate

    plan = io.read_npz(Path(__file__).resolve().parent / "data" / "berkeley_optimum.npz")
    ref = Reference.from_plan(robot, plan, 0.15, 0.22)
    # the 30 ms ZMP blend these measurements were made with (the default until 1eb8e8e)
    gains = Gains(
        servo_kp=300.0, servo_kd=6.0, k_p=2.0, k_c=3.0, footstep_correction=False, zmp_blend=0.03
    )
    res = simulate(robot, ref, SimSettings(steps=12, gains=gains))
    assert not res.fell and res.steps_completed == 12
    later = np.asarray(res.cost_per_step[1:])
    assert later.max() < 1.15 * later.min(), res.cost_per_step  # measured: 3.84-3.99 J
    assert later.mean() < 1.5 * float(plan["cost"]), res.cost_per_step  # measured: 1.3x
    on = simulate(robot, ref, SimSettings(steps=12, gains=replace(gains, footstep_correction=True)))
    grown = np.asarray(on.cost_per_step[1:])
    assert on.fell or grown.max() > 1.3 * grown.min(), on.cost_per_step  # 3.7 -> 15.9 J, fell
    # A 5 ms ZMP blend (its committed walk's) instead of 30 ms: every step within 20 % of the
    # plan (measured: 3.20-3.32 J against 2.99 J)
    quick = simulate(robot, ref, SimSettings(steps=12, gains=replace(gains, zmp_blend=0.005)))
    assert not quick.fell and max(quick.cost_per_step) < 1.2 * float(plan["cost"]), quick
