"""Stance dynamics against MuJoCo's C library (mj_inverse, mj_jacSite, mj_kinematics)."""

import copy
import os
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxwalk.dynamics import friction_qfrc, stance_dynamics, stance_dynamics_jit


def random_states(robot, n, seed):
    """Random leg states inside the joint ranges."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.angle_limit.T
    q = rng.uniform(lo + 0.05, hi - 0.05, size=(n, 12))
    qd = rng.uniform(-2, 2, size=(n, 12))
    qdd = rng.uniform(-20, 20, size=(n, 12))
    return q, qd, qdd


def c_reference(robot, qpos, qvel, qacc, site):
    """qfrc_inverse and the site Jacobian from MuJoCo C, constraints off (no contacts/limits).
    On a copy of the robot's model: the robot itself is never changed (its programs' key,
    `programs.robot_digest`, is its model's bytes)."""
    m = copy.copy(robot.mj_model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.qacc[:] = qpos, qvel, qacc
    mujoco.mj_inverse(m, d)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, site)
    qfrc = d.qfrc_inverse + friction_qfrc(robot, qvel)  # a constraint force: add it back
    return d, qfrc, np.vstack([jp, jr])


@pytest.mark.parametrize("stance", ["left", "right"])
def test_torques_and_wrench_reproduce_mj_inverse(biped, stance):
    q, qd, qdd = random_states(biped, 20, seed=1 if stance == "left" else 2)
    out = stance_dynamics_jit(biped, q, qd, qdd, stance)
    assert out.tau.dtype == jnp.float64
    site = mujoco.mj_name2id(biped.mj_model, mujoco.mjtObj.mjOBJ_SITE, f"{stance}_sole")
    for i in range(len(q)):
        _, qfrc, jac = c_reference(biped, out.qpos[i], out.qvel[i], out.qacc[i], site)
        tau_full = np.zeros(biped.mj_model.nv)
        tau_full[biped.leg_dofs] = out.tau[i]
        rhs = tau_full + jac.T @ np.asarray(out.wrench[i])
        np.testing.assert_allclose(rhs, qfrc, rtol=0, atol=1e-8 * np.abs(qfrc).max())


@pytest.mark.parametrize("stance", ["left", "right"])
def test_stance_sole_pinned_per_mujoco_kinematics(biped, stance):
    q, qd, qdd = random_states(biped, 10, seed=3)
    out = stance_dynamics_jit(biped, q, qd, qdd, stance)
    m = biped.mj_model
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{stance}_sole")
    d = mujoco.MjData(m)
    for i in range(len(q)):
        d.qpos[:], d.qvel[:], d.qacc[:] = out.qpos[i], out.qvel[i], out.qacc[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        np.testing.assert_allclose(d.site_xpos[site], 0, atol=1e-12)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), np.eye(3), atol=1e-12)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
        np.testing.assert_allclose(vel, 0, atol=1e-12)
        # acceleration: MuJoCo's post-constraint RNE from qacc; the world's "acceleration" is
        # -gravity there (accelerometer convention), so a pinned site reads (0, 0, +g).
        mujoco.mj_comVel(m, d)
        mujoco.mj_rnePostConstraint(m, d)
        acc = np.zeros(6)
        mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
        np.testing.assert_allclose(acc[:3], 0, atol=1e-10)
        np.testing.assert_allclose(acc[3:], -m.opt.gravity, atol=1e-10)
        np.testing.assert_allclose(out.com[i], d.subtree_com[biped.root_body], atol=1e-12)


def test_zmp_of_a_robot_standing_still_is_the_com_projection(biped):
    q, _, _ = random_states(biped, 8, seed=4)
    z = np.zeros_like(q)
    out = stance_dynamics_jit(biped, q, z, z, "left")
    np.testing.assert_allclose(out.zmp, out.com[:, :2], atol=1e-12)
    # and the wrench is just the weight
    np.testing.assert_allclose(out.wrench[:, 2], biped.mass * 9.81, rtol=1e-12)
    np.testing.assert_allclose(out.wrench[:, :2], 0, atol=1e-9)


def test_gradient_matches_central_differences(biped):
    q, qd, qdd = random_states(biped, 3, seed=5)
    rng = np.random.default_rng(6)
    wt, ww = rng.normal(size=(3, 12)), rng.normal(size=(3, 6))

    def scalar(q, qd, qdd):
        o = stance_dynamics(biped, q, qd, qdd, "left")
        return jnp.sum(wt * o.tau) + jnp.sum(ww * o.wrench) + jnp.sum(o.zmp)

    f = jax.jit(scalar)
    with jax.disable_jit():  # op by op: the reverse pass compiles for longer than it runs
        grads = jax.grad(scalar, argnums=(0, 1, 2))(q, qd, qdd)
    eps = 1e-6
    for arg in range(3):
        x = [q, qd, qdd]
        g_fd = np.zeros_like(q)
        for idx in np.ndindex(q.shape):
            xp = [a.copy() for a in x]
            xm = [a.copy() for a in x]
            xp[arg][idx] += eps
            xm[arg][idx] -= eps
            g_fd[idx] = (f(*xp) - f(*xm)) / (2 * eps)
        np.testing.assert_allclose(grads[arg], g_fd, rtol=1e-6, atol=1e-6 * np.abs(g_fd).max())


def test_any_batch_shape_and_float32(biped):
    q, qd, qdd = random_states(biped, 6, seed=7)
    q64 = stance_dynamics_jit(biped, q, qd, qdd, "left")
    shaped = stance_dynamics_jit(
        biped, q.reshape(2, 3, 12), qd.reshape(2, 3, 12), qdd.reshape(2, 3, 12), "left"
    )
    assert shaped.tau.shape == (2, 3, 12) and shaped.qpos.shape == (2, 3, 19)
    np.testing.assert_allclose(shaped.tau.reshape(6, 12), q64.tau, atol=1e-12)
    f32 = stance_dynamics_jit(biped, *(jnp.asarray(a, jnp.float32) for a in (q, qd, qdd)), "left")
    assert f32.tau.dtype == jnp.float32
    np.testing.assert_allclose(f32.tau, q64.tau, rtol=1e-3, atol=1e-2)


def test_a_pipeline_traced_without_the_xla_flag_warns_once(monkeypatch):
    from jaxwalk import runtime

    monkeypatch.setattr(runtime, "_warned", False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")
    with pytest.warns(RuntimeWarning, match="xla_cpu_use_fusion_emitters=false"):
        runtime.check_flags()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        runtime.check_flags()  # once per process
    monkeypatch.setattr(runtime, "_warned", False)
    runtime.set_xla_flags()
    assert "--xla_cpu_max_isa=AVX2 --xla_cpu_use_fusion_emitters=false" == os.environ["XLA_FLAGS"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        runtime.check_flags()
