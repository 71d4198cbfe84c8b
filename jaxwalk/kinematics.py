"""Stance kinematics: leg joint states -> the whole floating-base model with the stance sole pinned.

During single support the stance sole is fixed at the world origin, axes aligned with the world
(x forward, z up). The tree is therefore walked from the stance foot: up the stance leg to the
pelvis (crossing each joint backwards), then down every other branch. The pelvis pose, twist and
acceleration follow from the joint states alone, exactly as the stance constraint (eq. 2) demands,
and no linear solve is needed.

Spatial quantities are in the world frame at the world origin (Featherstone's convention):
twist V = (omega, v_O) where v_O is the velocity of the body-fixed point at the origin; spatial
acceleration A = dV/dt. A hinge with world axis a through world point x has motion S = (a, x x a).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxwalk import spatial as sp
from jaxwalk.robot import Robot


# ------------------------------------------------------------------ the static plan
@dataclasses.dataclass(frozen=True)
class Const:
    """Fixed transform: frame' = frame * (pos, rot)."""

    pos: tuple
    rot: tuple


@dataclasses.dataclass(frozen=True)
class Hinge:
    """Leg hinge k: rotation about `axis` through `anchor` (both in the frame before it)."""

    k: int
    anchor: tuple
    axis: tuple


@dataclasses.dataclass(frozen=True)
class Plan:
    """How to walk the tree for one stance side. Built once per (robot, stance), in numpy."""

    stance: str
    segments: dict  # body -> list of Const/Hinge from its parent's frame to its own
    path: tuple  # stance foot body, its parent, ..., the root (pelvis)
    forward: tuple  # every other moving body, parents first
    foot_pose: tuple  # (pos, rot) of the stance foot body in the world
    tree_parent: dict  # parent in the stance-foot-rooted tree (None for the foot)
    hinge_body: dict  # leg index k -> body holding that hinge
    bodies: tuple  # every moving body, in the order walked


def _compose_const(a: Const, b: Const) -> Const:
    ra, rb = np.array(a.rot), np.array(b.rot)
    return Const(sp.vconst(np.array(a.pos) + ra @ np.array(b.pos)), sp.mconst(ra @ rb))


def _segments(model: mujoco.MjModel, body: int, leg_of_joint: dict, qpos0: np.ndarray) -> list:
    segs = [
        Const(sp.vconst(model.body_pos[body]), sp.mconst(sp.quat_to_mat(model.body_quat[body])))
    ]
    for j in np.flatnonzero(model.jnt_bodyid == body):
        jt = model.jnt_type[j]
        anchor, axis = model.jnt_pos[j], model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j])
        adr = model.jnt_qposadr[j]
        if jt == mujoco.mjtJoint.mjJNT_FREE:
            continue
        if int(j) in leg_of_joint:
            segs.append(Hinge(leg_of_joint[int(j)], sp.vconst(anchor), sp.vconst(axis)))
            continue
        # A locked joint is a fixed transform at its nominal value.
        if jt == mujoco.mjtJoint.mjJNT_HINGE:
            th = qpos0[adr]
            r = np.array(sp.axis_rotation(axis, np.cos(th), np.sin(th)))
        elif jt == mujoco.mjtJoint.mjJNT_BALL:
            r = sp.quat_to_mat(qpos0[adr : adr + 4])
        else:  # slide
            segs.append(Const(sp.vconst(axis * qpos0[adr]), sp.IDENTITY))
            continue
        segs.append(Const(sp.vconst(anchor - r @ anchor), sp.mconst(r)))
    merged = [segs[0]]
    for s in segs[1:]:
        if isinstance(s, Const) and isinstance(merged[-1], Const):
            merged[-1] = _compose_const(merged[-1], s)
        else:
            merged.append(s)
    return merged


@functools.cache
def plan(robot: Robot, stance: str) -> Plan:
    """The tree walk for `stance` ("left" or "right") of `robot`."""
    if stance not in ("left", "right"):
        raise ValueError(f"stance must be 'left' or 'right', got {stance!r}")
    m = robot.mj_model
    jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot.leg_joints]
    leg_of_joint = {int(j): k for k, j in enumerate(jids)}
    root = robot.root_body
    moving = [b for b in range(1, m.nbody) if b == root or _below(m, b, root)]
    segments = {b: _segments(m, b, leg_of_joint, robot.locked_qpos) for b in moving}
    foot = robot.sole[stance].body
    path = [foot]
    while path[-1] != root:
        path.append(int(m.body_parentid[path[-1]]))
    forward = [b for b in moving if b not in path]
    tree_parent = {foot: None}
    for c, p in zip(path, path[1:]):
        tree_parent[p] = c
    for b in forward:
        tree_parent[b] = int(m.body_parentid[b])
    # Stance sole frame = world: R_foot @ R_site = I, p_foot + R_foot @ offset = 0.
    pt = robot.sole[stance]
    r_foot = pt.rot.T
    foot_pose = (sp.vconst(-r_foot @ pt.offset), sp.mconst(r_foot))
    hinge_body = {s.k: b for b in moving for s in segments[b] if isinstance(s, Hinge)}
    return Plan(
        stance,
        segments,
        tuple(path),
        tuple(forward),
        foot_pose,
        tree_parent,
        hinge_body,
        tuple(path) + tuple(forward),
    )


def _below(m, b, root) -> bool:
    while b > 0:
        b = int(m.body_parentid[b])
        if b == root:
            return True
    return False


# ------------------------------------------------------------------ the tree walk
class BodyState(NamedTuple):
    """One body in the world, tuple (SoA) form: rotation, origin, twist and spatial acceleration."""

    rot: tuple
    pos: tuple
    omega: tuple
    vel: tuple  # v_O
    alpha: tuple
    acc: tuple  # dv_O/dt


def _mcross_motion(v_omega, v_lin, s_omega, s_lin):
    return sp.cross(v_omega, s_omega), sp.vadd(sp.cross(v_omega, s_lin), sp.cross(v_lin, s_omega))


def _hinge_motion(frame_rot, frame_pos, seg: Hinge):
    a = sp.matvec(frame_rot, seg.axis)
    x = sp.vadd(frame_pos, sp.matvec(frame_rot, seg.anchor))
    return a, sp.cross(x, a)


def _cos_sin(q):
    """cos q and sin q, on a CPU each computed once.

    XLA's CPU fusion copies an elementwise sine into every fusion that reads it (its input is
    no larger than its output, so by XLA's measure the copy adds no memory traffic): in a
    linearisation of the paper layout the trace's 48 sines became 3401 in the compiled program,
    and a quarter of its time went to libm's sincos. There a loop whose trip count XLA cannot
    read (one trip; two where q's first entry is NaN, to the same values) computes them in a
    computation of its own, which no fusion reaches into, and the derivative rule reuses
    them. Elsewhere (GPU) the plain functions: a loop there costs a device-to-host copy of
    its condition per trip."""
    if jax.default_backend() != "cpu":
        return jnp.cos(q), jnp.sin(q)
    return _cos_sin_once(q)


@jax.custom_jvp
def _cos_sin_once(q):
    first = q.reshape(-1)[0]
    trips = 1 + (first != first).astype(jnp.int32)

    def body(carry):
        i, _, _ = carry
        return i + 1, jnp.cos(q), jnp.sin(q)

    _, c, s = jax.lax.while_loop(lambda carry: carry[0] < trips, body, (0, q, q))
    return c, s


@_cos_sin_once.defjvp
def _cos_sin_jvp(primals, tangents):
    (q,), (t,) = primals, tangents
    c, s = _cos_sin_once(q)
    return (c, s), (-s * t, c * t)


def _rot_of(seg: Hinge, q):
    return sp.axis_rotation(seg.axis, *_cos_sin(q))


def _forward(st: BodyState, seg, qs, motions):
    """Cross one segment from the parent side to the child side."""
    if isinstance(seg, Const):
        rot = sp.matmul(st.rot, seg.rot)
        pos = sp.vadd(st.pos, sp.matvec(st.rot, seg.pos))
        return st._replace(rot=rot, pos=pos)
    q, qd, qdd = (x[seg.k] for x in qs)
    rq = _rot_of(seg, q)
    rot = sp.matmul(st.rot, rq)
    pos = sp.vadd(st.pos, sp.matvec(st.rot, sp.vsub(seg.anchor, sp.matvec(rq, seg.anchor))))
    s_w, s_v = _hinge_motion(rot, pos, seg)
    motions[seg.k] = (s_w, s_v)
    omega = sp.vadd(st.omega, sp.vscale(qd, s_w))
    vel = sp.vadd(st.vel, sp.vscale(qd, s_v))
    cw, cv = _mcross_motion(omega, vel, s_w, s_v)
    alpha = sp.vadd(st.alpha, sp.vscale(qdd, s_w), sp.vscale(qd, cw))
    acc = sp.vadd(st.acc, sp.vscale(qdd, s_v), sp.vscale(qd, cv))
    return BodyState(rot, pos, omega, vel, alpha, acc)


def _backward(st: BodyState, seg, qs, motions):
    """Cross one segment from the child side back to the parent side."""
    if isinstance(seg, Const):
        rot = sp.matmul(st.rot, sp.transpose(seg.rot))
        pos = sp.vsub(st.pos, sp.matvec(rot, seg.pos))
        return st._replace(rot=rot, pos=pos)
    q, qd, qdd = (x[seg.k] for x in qs)
    s_w, s_v = _hinge_motion(st.rot, st.pos, seg)
    motions[seg.k] = (s_w, s_v)
    rq = _rot_of(seg, q)
    rot = sp.matmul(st.rot, sp.transpose(rq))
    pos = sp.vadd(sp.vsub(st.pos, sp.matvec(rot, seg.anchor)), sp.matvec(st.rot, seg.anchor))
    cw, cv = _mcross_motion(st.omega, st.vel, s_w, s_v)
    omega = sp.vsub(st.omega, sp.vscale(qd, s_w))
    vel = sp.vsub(st.vel, sp.vscale(qd, s_v))
    alpha = sp.vsub(sp.vsub(st.alpha, sp.vscale(qdd, s_w)), sp.vscale(qd, cw))
    acc = sp.vsub(sp.vsub(st.acc, sp.vscale(qdd, s_v)), sp.vscale(qd, cv))
    return BodyState(rot, pos, omega, vel, alpha, acc)


def walk_tree(robot: Robot, stance: str, q, qd, qdd):
    """Every moving body's world state for leg states q, qd, qdd.

    Args:
      q, qd, qdd: sequences of 12 arrays (any common batch shape), leg_joints order: rad, rad/s,
        rad/s^2.

    Returns:
      (bodies, motions): {body id: BodyState}, {leg index: (S_omega, S_lin)} joint motion axes.
    """
    p = plan(robot, stance)
    qs = (q, qd, qdd)
    zero = (0.0, 0.0, 0.0)
    pos, rot = p.foot_pose
    bodies = {p.path[0]: BodyState(rot, pos, zero, zero, zero, zero)}
    motions = {}
    for child, parent in zip(p.path, p.path[1:]):
        st = bodies[child]
        for seg in reversed(p.segments[child]):
            st = _backward(st, seg, qs, motions)
        bodies[parent] = st
    for b in p.forward:
        st = bodies[int(robot.mj_model.body_parentid[b])]
        for seg in p.segments[b]:
            st = _forward(st, seg, qs, motions)
        bodies[b] = st
    return bodies, motions


def point_state(st: BodyState, offset):
    """World position, velocity and (classical) acceleration of a point fixed on a body."""
    x = sp.vadd(st.pos, sp.matvec(st.rot, sp.vconst(offset)))
    v = sp.vadd(st.vel, sp.cross(st.omega, x))
    a = sp.vadd(st.acc, sp.cross(st.alpha, x), sp.cross(st.omega, v))
    return x, v, a


def unstack(x) -> list:
    """(..., 12) array -> list of 12 arrays (...)."""
    x = jnp.asarray(x)
    if x.shape[-1] != 12:
        raise ValueError(f"leg arrays must have 12 entries on the last axis, got shape {x.shape}")
    return [x[..., k] for k in range(12)]


class StanceKinematics(NamedTuple):
    """Whole-model state with the stance sole pinned at the origin. Leading batch shape (...).

    qpos (..., nq), qvel (..., nv), qacc (..., nv): MuJoCo's layout and free-joint convention
    (linear velocity of the pelvis origin in the world frame, angular velocity in the pelvis frame).
    com (..., 3) m: centre of mass, world.
    """

    qpos: jnp.ndarray
    qvel: jnp.ndarray
    qacc: jnp.ndarray
    com: jnp.ndarray


def whole_model_state(robot: Robot, bodies, q, qd, qdd):
    """Assemble qpos, qvel, qacc in MuJoCo's layout from the tree walk."""
    m = robot.mj_model
    st = bodies[robot.root_body]
    x, v, a = point_state(st, (0.0, 0.0, 0.0))
    quat = sp.mat_to_quat(st.rot)
    w_local = sp.matTvec(st.rot, st.omega)
    al_local = sp.matTvec(st.rot, st.alpha)
    like = q[0]
    qpos_cols = [float(c) for c in robot.locked_qpos]
    qvel_cols = [0.0] * m.nv
    qacc_cols = [0.0] * m.nv
    qpos_cols[0:3] = x
    qpos_cols[3:7] = [quat[..., i] for i in range(4)]
    qvel_cols[0:3], qvel_cols[3:6] = v, w_local
    qacc_cols[0:3], qacc_cols[3:6] = a, al_local
    for k in range(12):
        qpos_cols[robot.leg_qpos[k]] = q[k]
        qvel_cols[robot.leg_dofs[k]] = qd[k]
        qacc_cols[robot.leg_dofs[k]] = qdd[k]

    def cols(c):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(z, like.dtype), like.shape) for z in c], -1)

    return cols(qpos_cols), cols(qvel_cols), cols(qacc_cols)


def com_of(robot: Robot, bodies):
    """Centre of mass (world), tuple form."""
    m = robot.mj_model
    total = 0.0
    acc = (0.0, 0.0, 0.0)
    for b, st in bodies.items():
        mass = float(m.body_mass[b])
        if mass == 0:
            continue
        c = sp.vadd(st.pos, sp.matvec(st.rot, sp.vconst(m.body_ipos[b])))
        acc = sp.vadd(acc, sp.vscale(mass, c))
        total += mass
    return sp.vscale(1.0 / total, acc)


def stance_kinematics(robot: Robot, q, qd, qdd, stance: str = "left") -> StanceKinematics:
    """Whole-model qpos, qvel, qacc and COM for leg states (..., 12), stance sole at the origin."""
    qs = [unstack(x) for x in (q, qd, qdd)]
    bodies, _ = walk_tree(robot, stance, *qs)
    qpos, qvel, qacc = whole_model_state(robot, bodies, *qs)
    return StanceKinematics(qpos, qvel, qacc, sp.stack(com_of(robot, bodies)))
