"""Stance dynamics (eq. 1-3): joint torques and the stance-foot contact wrench by Newton-Euler.

The tree is walked from the stance foot (see kinematics.py), so the robot is a fixed-base tree
rooted at the stance sole: every joint torque comes straight out of the backward pass and the
root force is the contact wrench W_L. This equals MuJoCo's floating-base inverse dynamics split as
qfrc_inverse = [0_6; tau] + J_L^T W_L (the rule of results.md), which the tests check against the
C library's mj_inverse. Armature, joint damping and stiffness of the MJCF are included exactly as
mj_inverse includes them; contacts and limits are not (the stance contact is the wrench itself).

Joint friction (the MJCF's `frictionloss` on a leg joint) is a constraint force in MuJoCo, so
mj_inverse with constraints off leaves it out; a motor must overcome it all the same, and on a
real robot it is a large part of the energy (Berkeley Humanoid: 2.5 J of friction work per step
against a 1.5 J plan without it). The torques here therefore include the Coulomb term
``frictionloss * tanh(qd / FRICTION_SPEED)`` (`joint_friction`), smooth so that the cost and
the torque limits keep their derivatives; the contact wrench is unchanged (friction is internal
to the joint). The rule against MuJoCo C becomes
``qfrc_inverse + S^T joint_friction(qd) = S^T tau + J^T W``. A robot without frictionloss (biped12)
has no such term at all, and its programs are unchanged.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import kinematics as kin
from jaxwalk import runtime
from jaxwalk import spatial as sp
from jaxwalk.robot import Robot

FRICTION_SPEED = 0.02  # rad/s: the joint rate at which the smooth Coulomb term reaches tanh(1)


def _coulomb(frictionloss, qd, xp=jnp):
    return frictionloss * xp.tanh(qd / FRICTION_SPEED)


def joint_friction(robot: Robot, qd):
    """Coulomb friction torque of the leg joints (..., 12), N m, for rates qd (..., 12) rad/s:
    frictionloss * tanh(qd / FRICTION_SPEED). numpy in, numpy out; JAX in, JAX out."""
    return _coulomb(robot.joint_friction, qd, np if isinstance(qd, np.ndarray) else jnp)


def friction_qfrc(robot: Robot, qvel) -> np.ndarray:
    """(nv,) the joint friction as a generalised force, for a whole-model qvel (nv,) (numpy):
    what mj_inverse with constraints off leaves out of qfrc_inverse, so that
    ``qfrc_inverse + friction_qfrc = S^T tau + J^T W`` for the planned torques."""
    out = np.zeros(robot.mj_model.nv)
    out[robot.leg_dofs] = joint_friction(robot, np.asarray(qvel, float)[robot.leg_dofs])
    return out


class StanceDynamics(NamedTuple):
    """One or many stance states (leading batch shape ...), SI units, world = stance sole frame.

    qpos (..., nq), qvel (..., nv), qacc (..., nv): whole model, MuJoCo's layout.
    tau (..., 12) N m: leg joint torques, leg_joints order.
    wrench (..., 6): contact force (N) then torque (N m) at the stance sole point, world frame.
    zmp (..., 2) m: zero-moment point in the stance sole frame (eq. 14).
    com (..., 3) m: centre of mass, world.
    """

    qpos: jnp.ndarray
    qvel: jnp.ndarray
    qacc: jnp.ndarray
    tau: jnp.ndarray
    wrench: jnp.ndarray
    zmp: jnp.ndarray
    com: jnp.ndarray


@functools.cache
def _inertia(robot: Robot):
    """Per body: mass, COM in the body frame, 3x3 inertia about the COM in the body frame."""
    m = robot.mj_model
    out = {}
    for b in range(1, m.nbody):
        mass = float(m.body_mass[b])
        if mass == 0 and not m.body_inertia[b].any():
            continue
        r = sp.quat_to_mat(m.body_iquat[b])
        out[b] = (mass, sp.vconst(m.body_ipos[b]), sp.mconst(r @ np.diag(m.body_inertia[b]) @ r.T))
    return out


def body_wrenches(robot: Robot, bodies):
    """Newton-Euler force each body needs: {body: (moment about the origin, force)}, gravity in."""
    g = sp.vconst(robot.mj_model.opt.gravity)
    out = {}
    for b, (mass, ipos, inertia) in _inertia(robot).items():
        if b not in bodies:
            continue
        st = bodies[b]
        w_b = sp.matTvec(st.rot, st.omega)
        al_b = sp.matTvec(st.rot, st.alpha)
        n_b = sp.vadd(sp.matvec(inertia, al_b), sp.cross(w_b, sp.matvec(inertia, w_b)))
        n_w = sp.matvec(st.rot, n_b)
        c, _, a_c = kin.point_state(st, ipos)
        f = sp.vscale(mass, sp.vsub(a_c, g))
        out[b] = (sp.vadd(n_w, sp.cross(c, f)), f)
    return out


def joint_torques_and_wrench(robot: Robot, stance: str, bodies, motions, q, qd, qdd):
    """Backward pass of the stance-rooted tree: leg torques (12 scalars) and the root wrench."""
    p = kin.plan(robot, stance)
    forces = body_wrenches(robot, bodies)
    zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    sub = {b: forces.get(b, zero) for b in p.bodies}
    for b in reversed(p.bodies):  # children before parents in the foot-rooted tree
        parent = p.tree_parent[b]
        if parent is not None:
            sub[parent] = (sp.vadd(sub[parent][0], sub[b][0]), sp.vadd(sub[parent][1], sub[b][1]))
    m = robot.mj_model
    on_path = set(p.path)
    tau = []
    for k in range(12):
        b = p.hinge_body[k]
        s_w, s_v = motions[k]
        if b in on_path:  # stance leg: what lies beyond the joint is the parent side, reversed
            mo, f = sub[int(m.body_parentid[b])]
            t = sp.neg(sp.add(sp.dot(s_w, mo), sp.dot(s_v, f)))
        else:
            mo, f = sub[b]
            t = sp.add(sp.dot(s_w, mo), sp.dot(s_v, f))
        dof = int(robot.leg_dofs[k])
        jnt = int(m.dof_jntid[dof])
        springref = float(m.qpos_spring[m.jnt_qposadr[jnt]])
        t = sp.add(
            t,
            sp.mul(float(m.dof_armature[dof]), qdd[k]),
            sp.mul(float(m.dof_damping[dof]), qd[k]),
            sp.mul(float(m.jnt_stiffness[jnt]), sp.sub(q[k], springref)),
        )
        if robot.joint_friction[k] > 0:  # the motor also overcomes the joint's friction
            t = sp.add(t, _coulomb(float(robot.joint_friction[k]), qd[k]))
        tau.append(t)
    moment, force = sub[p.path[0]]
    return tau, (force, moment)


def zmp_of(force, moment):
    """ZMP in the stance sole frame from the wrench at the sole point (eq. 14)."""
    return sp.neg(moment[1]) / force[2], moment[0] / force[2]


def stance_dynamics(robot: Robot, q, qd, qdd, stance: str = "left") -> StanceDynamics:
    """Inverse dynamics of single support with the `stance` sole pinned at the origin.

    Args:
      robot: from load_robot.
      q, qd, qdd: (..., 12) leg joint angles (rad), rates (rad/s), accelerations (rad/s^2) in
        robot.leg_joints order; any common leading batch shape. Differentiable; jit it at the
        call site, or use `stance_dynamics_jit`.
      stance: "left" or "right".

    Returns:
      StanceDynamics with qpos, qvel, qacc, tau, wrench, zmp, com.
    """
    runtime.check_flags()  # at trace time: every pipeline of jaxwalk comes through here
    qs = [kin.unstack(x) for x in jnp.broadcast_arrays(*map(jnp.asarray, (q, qd, qdd)))]
    bodies, motions = kin.walk_tree(robot, stance, *qs)
    tau, (force, moment) = joint_torques_and_wrench(robot, stance, bodies, motions, *qs)
    qpos, qvel, qacc = kin.whole_model_state(robot, bodies, *qs)
    like = qs[0][0]

    def st(v):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) for x in v], -1)

    return StanceDynamics(
        qpos=qpos,
        qvel=qvel,
        qacc=qacc,
        tau=st(tau),
        wrench=st(tuple(force) + tuple(moment)),
        zmp=st(zmp_of(force, moment)),
        com=st(kin.com_of(robot, bodies)),
    )


stance_dynamics_jit = jax.jit(stance_dynamics, static_argnames=("robot", "stance"))
