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

N = 20  # states per batch: every compiled check below is one program per stance (20, 12)


def random_states(robot, n, seed):
    """Random leg states inside the joint ranges."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.angle_limit.T
    q = rng.uniform(lo + 0.05, hi - 0.05, size=(n, 12))
    qd = rng.uniform(-2, 2, size=(n, 12))
    qdd = rng.uniform(-20, 20, size=(n, 12))
    return q, qd, qdd


def dynamics_op_by_op(robot, q, qd, qdd, stance):
    """stance_dynamics run without compiling it: for another robot's check at a few states, a
    second or two instead of a program of its own (about 10 s to compile on 2 cores)."""
    with jax.disable_jit():
        return stance_dynamics(robot, q, qd, qdd, stance)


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
    q, qd, qdd = random_states(biped, N, seed=1 if stance == "left" else 2)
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
    q, qd, qdd = random_states(biped, N, seed=3)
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
    q, _, _ = random_states(biped, N, seed=4)
    z = np.zeros_like(q)
    out = stance_dynamics_jit(biped, q, z, z, "left")
    np.testing.assert_allclose(out.zmp, out.com[:, :2], atol=1e-12)
    # and the wrench is just the weight
    np.testing.assert_allclose(out.wrench[:, 2], biped.mass * 9.81, rtol=1e-12)
    np.testing.assert_allclose(out.wrench[:, :2], 0, atol=1e-9)


def test_gradient_matches_central_differences(biped):
    """The reverse pass, op by op (compiled, it takes longer than it runs here), against central
    differences of the compiled forward pass: a state's outputs depend on that state only, so
    one column perturbed in all N states at once gives N rows of finite differences."""
    q, qd, qdd = random_states(biped, N, seed=5)
    rng = np.random.default_rng(6)
    wt, ww = rng.normal(size=(N, 12)), rng.normal(size=(N, 6))

    def per_state(o):  # (N,) one weighted sum of each state's torques, wrench and ZMP
        return jnp.sum(wt * o.tau, -1) + jnp.sum(ww * o.wrench, -1) + jnp.sum(o.zmp, -1)

    def scalar(q, qd, qdd):
        return jnp.sum(per_state(stance_dynamics(biped, q, qd, qdd, "left")))

    with jax.disable_jit():
        grads = jax.grad(scalar, argnums=(0, 1, 2))(q, qd, qdd)
    eps = 1e-6
    for arg in range(3):
        g_fd = np.zeros_like(q)
        for j in range(12):
            sides = []
            for sign in (1, -1):
                x = [a.copy() for a in (q, qd, qdd)]
                x[arg][:, j] += sign * eps
                sides.append(np.asarray(per_state(stance_dynamics_jit(biped, *x, "left"))))
            g_fd[:, j] = (sides[0] - sides[1]) / (2 * eps)
        np.testing.assert_allclose(grads[arg], g_fd, rtol=1e-6, atol=1e-6 * np.abs(g_fd).max())


def test_any_batch_shape_and_float32(biped):
    """Other batch shapes and float32, op by op (each would be another program to compile),
    against the compiled (N, 12) float64 program."""
    q, qd, qdd = random_states(biped, N, seed=7)
    q64 = stance_dynamics_jit(biped, q, qd, qdd, "left")
    with jax.disable_jit():
        shaped = stance_dynamics(biped, *(a.reshape(4, 5, 12) for a in (q, qd, qdd)), "left")
        f32 = stance_dynamics(biped, *(jnp.asarray(a, jnp.float32) for a in (q, qd, qdd)), "left")
    assert shaped.tau.shape == (4, 5, 12) and shaped.qpos.shape == (4, 5, 19)
    np.testing.assert_allclose(shaped.tau.reshape(N, 12), q64.tau, atol=1e-12)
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
