"""A planned double-support phase: both soles flat on their footprints while the weight moves
from both feet onto one (before the start step) or back (after the stop step).

With both feet on the floor the robot is a closed chain: the pelvis pose decides the joint
angles (each leg's inverse kinematics onto its footprint), so the phase is planned as a
minimum-jerk path of the pelvis pose (zero velocity and acceleration at both ends, so it joins
the start and stop steps, which begin and end at rest) with both legs solved exactly at every
sample. Its joint rates and accelerations are central differences of those exact solutions.

The contact wrench is then not unique: six equations (the free-flyer rows of the equations of
motion) for the twelve wrench components of the two feet. Per sample the split is chosen by a
small QP: the least (limit-scaled) joint torques, subject to the free-flyer rows, unilateral
contact, eq. 13's friction cone with torsion and eq. 14's centre-of-pressure rectangle per foot
(the same settings as the single-support constraints), and a load bound on the foot that is
being unloaded: its normal force at most (1 - b(t)) m g, with b the path's minimum-jerk
profile, so that it carries nothing when it lifts (the single-support step then starts with
torques that do not jump). The joint torques follow from the equations of motion:

    S^T tau + J_left^T w_left + J_right^T w_right = qfrc_inverse + S^T joint_friction(qd)

(qfrc_inverse from mj_inverse of q, qd, qdd; the MJCF's joint friction, which mj_inverse leaves
out, as in `jaxwalk.dynamics`)
with w = (force, torque) of the floor on each sole at its sole point, world frame; `check`
re-evaluates that with MuJoCo C. What this phase does not do: the pelvis path is prescribed
(minimum jerk), not searched for the least energy as the steps are; its positive work is small
(the motion is slow and close to static) and is reported.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import scipy.optimize

from jaxwalk.config import Constraints, Solver
from jaxwalk.dynamics import friction_qfrc
from jaxwalk.robot import Robot

TOL = Solver().tol  # the steps' feasibility rule, each limit in its own unit
G = 9.81
SIDES = ("left", "right")


@dataclasses.dataclass(frozen=True)
class WeightShift:
    """A planned double-support phase, sampled on a uniform grid (K samples).

    Attributes:
        t: (K,) s from the phase's start.
        qpos, qvel, qacc: (K, nq), (K, nv), (K, nv): the whole-model state, MuJoCo's layout, in
            the frame of the step it joins (left sole at the origin).
        tau: (K, 12) N m, leg order. wrench: (K, 2, 6) the floor's force (N) and torque (N m) on
            the left and the right sole at its sole point, world frame.
        zmp: (K, 2) m, the centre of pressure of both feet together (world = left sole frame).
        com, com_vel: (K, 3) m, m/s. share: (K,) the right foot's part of the total normal force.
        cost: positive work of the joint torques, J (eq. 5, rectangle rule on the samples).
        into_standing: the right foot's load rises from zero (after a stop step) instead of
            falling to zero (before a start step).
    """

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray
    tau: np.ndarray
    wrench: np.ndarray
    zmp: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    share: np.ndarray
    cost: float
    into_standing: bool

    def as_plan(self) -> dict[str, np.ndarray]:
        """best.npz-like arrays (t, qpos, qvel, tau, zmp, cost) for `simulate.Reference`."""
        return {
            "t": self.t,
            "qpos": self.qpos,
            "qvel": self.qvel,
            "qacc": self.qacc,
            "tau": self.tau,
            "zmp": self.zmp,
            "cost": np.float64(self.cost),
        }


def _sole(m, d, robot: Robot, side: str) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and frame (3, 3) of a sole point (after mj_kinematics)."""
    p = robot.sole[side]
    rot = d.xmat[p.body].reshape(3, 3)
    return d.xpos[p.body] + rot @ p.offset, rot @ p.rot


def _footprints(m, d, robot: Robot) -> dict:
    """{side: (position, frame)} of both soles as they stand now (copies; after mj_kinematics)."""
    return {s: tuple(a.copy() for a in _sole(m, d, robot, s)) for s in SIDES}


def _rot_err(target: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Rotation vector (world) taking `rot` to `target` (exact for any angle below pi)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, (target @ rot.T).reshape(-1))
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def _sole_jac(m, d, robot: Robot, side: str) -> np.ndarray:
    """(6, nv): linear then angular Jacobian of a sole point, world frame (after mj_comPos)."""
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    pos, _ = _sole(m, d, robot, side)
    mujoco.mj_jac(m, d, jp, jr, pos, robot.sole[side].body)
    return np.vstack([jp, jr])


def feet_on(m, d, robot: Robot, qpos: np.ndarray, feet: dict, iters: int = 50) -> np.ndarray:
    """qpos with the pelvis as given and each leg's 6 angles solved (Newton) so that its sole
    pose is ``feet[side]`` = (position (3,), frame (3, 3)). Raises ValueError if a leg cannot
    reach (residual above 1e-11 m / rad after `iters` steps)."""
    q = np.array(qpos, float)
    for _ in range(iters):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # mj_jac reads cdof
        res, rows = [], []
        for side in SIDES:
            pos, rot = _sole(m, d, robot, side)
            res.append(np.concatenate([feet[side][0] - pos, _rot_err(feet[side][1], rot)]))
            rows.append(_sole_jac(m, d, robot, side)[:, robot.leg_dofs])
        r = np.concatenate(res)
        if np.abs(r).max() < 1e-13:
            break
        jac = np.vstack(rows)
        step = np.linalg.lstsq(jac, r, rcond=None)[0]
        q[robot.leg_qpos] += step
    else:
        if np.abs(r).max() > 1e-11:
            raise ValueError(f"the legs do not reach both footprints (residual {np.abs(r).max()})")
    return q


def standing_pose(
    robot: Robot, q_near: np.ndarray, feet: dict, com_xy: np.ndarray, iters: int = 100
) -> np.ndarray:
    """The pose near ``q_near`` (its pelvis height and orientation) with both soles on
    ``feet`` and the COM over ``com_xy`` (2,): the standing pose of a start or stop."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    q = np.array(q_near, float)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    body = robot.root_body
    rot0 = d.xmat[body].reshape(3, 3).copy()
    jc = np.zeros((3, m.nv))
    for _ in range(iters):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSubtreeCom(m, d, jc, body)
        err = com_xy - d.subtree_com[body][:2]
        if np.abs(err).max() < 1e-12:
            break
        # Move the pelvis horizontally (orientation and height kept), legs re-solved.
        step = np.linalg.lstsq(jc[:2, :2], err, rcond=None)[0]
        q[:2] += step
        q = feet_on(m, d, robot, q, feet)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    if np.abs(_rot_err(rot0, d.xmat[body].reshape(3, 3))).max() > 1e-9:
        raise AssertionError("the pelvis orientation moved")  # only its position is changed
    return q


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def _split_qp(a_eq, b_eq, t_aff, t_lin, tau_scale, rots, bounds, fz_max, fz_scale):
    """The least-torque wrench split at one sample (module docstring); returns w (12,)."""
    mu, kappa, rect = bounds

    def tau_of(w):
        return t_aff + t_lin @ w

    def objective(w):
        r = tau_of(w) / tau_scale
        return float(r @ r + 1e-8 * (w @ w) / G**2)

    def gradient(w):
        r = tau_of(w) / tau_scale
        return 2.0 * (t_lin.T @ (r / tau_scale)) + 2e-8 * w / G**2

    rear, front, half = rect

    def inequalities(w):
        out = []
        for i, rot in enumerate(rots):
            f, n = rot.T @ w[6 * i : 6 * i + 3], rot.T @ w[6 * i + 3 : 6 * i + 6]
            fz = f[2]
            # eq. 13's cone with torsion, |f_xy| + |n_z| / kappa <= mu f_z, through its inner
            # polytope |f_x| + |f_y| + |n_z| / kappa <= mu f_z: linear, so the QP stays one.
            out += [fz] + [
                mu * fz - sx * f[0] - sy * f[1] - sz * n[2] / kappa
                for sx in (-1.0, 1.0)
                for sy in (-1.0, 1.0)
                for sz in (-1.0, 1.0)
            ]
            out += [
                front * fz + n[1],  # CoP x = -n_y / f_z <= front
                rear * fz - n[1],  # CoP x >= -rear
                half * fz - n[0],  # CoP y = n_x / f_z <= half
                half * fz + n[0],
            ]
        out.append(fz_max - (rots[1].T @ w[6:9])[2])  # the unloaded foot (right)
        return np.array(out)

    if fz_max <= 0.0:  # the right foot carries nothing: the left foot's wrench is the total
        # (the one feasible point; SLSQP may call such a degenerate set "incompatible", as it
        # did on an AMD EPYC at the ends of the shift). Nothing is chosen here: this is the
        # joined step's own state, so it is held to the steps' own rule, TOL in each unit (N
        # for the force and friction rows, m for the CoP rows), not to the QP's precision.
        w = np.zeros(12)
        w[:6] = np.linalg.solve(a_eq[:, :6], b_eq)
        rows = inequalities(w)
        fz = (rots[0].T @ w[:3])[2]
        unit = np.r_[np.ones(9), np.full(4, max(fz, 1e-3 * fz_scale))]  # the left foot's rows
        excess = max(0.0, -(rows[:13] / unit).min())
        return w, excess <= TOL, f"the left foot alone, limits exceeded by {excess:.1e} (N or m)"

    # Solved in units of the weight (forces) and the weight times 0.1 m (torques), so that
    # every variable and constraint is of order one.
    unit = np.tile(np.r_[np.full(3, fz_scale), np.full(3, 0.1 * fz_scale)], 2)
    z0 = np.linalg.lstsq(a_eq * unit, b_eq, rcond=None)[0]
    sol = scipy.optimize.minimize(
        lambda z: objective(unit * z),
        z0,
        jac=lambda z: unit * gradient(unit * z),
        method="SLSQP",
        constraints=[
            {
                "type": "eq",
                "fun": lambda z: (a_eq @ (unit * z) - b_eq) / fz_scale,
                "jac": lambda z: a_eq * unit / fz_scale,
            },
            {"type": "ineq", "fun": lambda z: inequalities(unit * z) / fz_scale},
        ],
        options={"maxiter": 1000, "ftol": 1e-15},
    )
    w = unit * sol.x
    w -= np.linalg.lstsq(a_eq, a_eq @ w - b_eq, rcond=None)[0]  # SLSQP holds them to ~1e-8
    violation = max(0.0, -inequalities(w).min()) / fz_scale
    # SLSQP's "positive directional derivative in the line search" (8) is the optimum to its
    # precision where the point is feasible.
    ok = sol.status in (0, 8) and violation < 1e-7
    return w, bool(ok), f"{sol.message}, violation {violation:.1e} of the weight"


def plan_weight_shift(
    robot: Robot,
    q_from: np.ndarray,
    q_to: np.ndarray,
    duration: float,
    *,
    into_standing: bool,
    constraints: Constraints = Constraints(),
    samples: int = 101,
    times: np.ndarray | None = None,
) -> WeightShift:
    """A double-support phase from the pose ``q_from`` to ``q_to`` (whole-model qpos, both at
    rest, both soles on the same footprints in both), ``duration`` s. The right foot is
    unloaded along the way (``into_standing`` False: standing -> the start step's first pose,
    all weight on the left foot at the end) or loaded (``into_standing`` True: the stop step's
    last pose -> standing). Sampled at ``samples`` uniform times from 0 to ``duration``, or at
    ``times`` (increasing, within [0, duration]). Raises ValueError where no split within the
    contact limits exists.
    """
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q_from
    mujoco.mj_kinematics(m, d)
    feet = _footprints(m, d, robot)
    d.qpos[:] = q_to
    mujoco.mj_kinematics(m, d)
    for s in SIDES:
        pos, rot = _sole(m, d, robot, s)
        if np.abs(pos - feet[s][0]).max() > 1e-9 or np.abs(rot - feet[s][1]).max() > 1e-9:
            raise ValueError(f"the {s} sole stands elsewhere at the end of the phase")
    body = robot.root_body
    start_pos = np.array(q_from[:3], float)
    end_pos = np.array(q_to[:3], float)
    qa, qb = np.array(q_from[3:7], float), np.array(q_to[3:7], float)

    def pose_at(t: float, guess: np.ndarray) -> np.ndarray:
        b = float(_min_jerk(np.array(t / duration)))
        q = np.array(guess, float)
        q[:3] = start_pos + b * (end_pos - start_pos)
        quat, dv = qa.copy(), np.zeros(3)
        mujoco.mju_subQuat(dv, qb, qa)  # the rotation from qa to qb, turned through b of it
        mujoco.mju_quatIntegrate(quat, dv, b)
        q[3:7] = quat
        return feet_on(m, d, robot, q, feet)

    t = np.linspace(0.0, duration, samples) if times is None else np.asarray(times, float)
    h = 1e-3 * duration
    qpos, qvel, qacc = [], [], []
    guess = np.array(q_from, float)
    for ti in t:
        q0 = pose_at(ti, guess)
        qm, qp = pose_at(ti - h, q0), pose_at(ti + h, q0)
        vm, vp = np.zeros(m.nv), np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, vm, h, qm, q0)
        mujoco.mj_differentiatePos(m, vp, h, q0, qp)
        qpos.append(q0)
        qvel.append(0.5 * (vm + vp))
        qacc.append((vp - vm) / h)
        guess = q0
    qpos, qvel, qacc = np.array(qpos), np.array(qvel), np.array(qacc)
    # At both ends the minimum-jerk profile has zero rate and acceleration and the feet are
    # fixed, so every joint is exactly at rest there (the one-sided difference is not).
    ends = (t <= 0.0) | (t >= duration)
    qvel[ends] = 0.0
    qacc[ends] = 0.0

    c = constraints
    rear, front, half = robot.sole_rect
    rect = (rear - c.zmp_margin, front - c.zmp_margin, half - c.zmp_margin)
    lo, hi = robot.torque_limit[:, 0], robot.torque_limit[:, 1]
    tau_scale = 0.5 * (hi - lo)
    base = np.setdiff1d(np.arange(m.nv), robot.leg_dofs)  # free flyer (and locked joints)
    weight = robot.mass * G
    taus, wrenches, zmps, coms, com_vels, shares = [], [], [], [], [], []
    jc = np.zeros((3, m.nv))
    for i, ti in enumerate(t):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[i], qvel[i], qacc[i]
        mujoco.mj_inverse(m, d)
        qfrc = d.qfrc_inverse + friction_qfrc(robot, qvel[i])  # friction: not in mj_inverse
        jac = np.vstack([_sole_jac(m, d, robot, s) for s in SIDES])  # (12, nv)
        b = float(_min_jerk(np.array(ti / duration)))
        share_max = b if into_standing else 1.0 - b
        rots = [feet[s][1] for s in SIDES]
        w, ok, message = _split_qp(
            jac[:, base].T,
            qfrc[base],
            qfrc[robot.leg_dofs],
            -jac[:, robot.leg_dofs].T,
            tau_scale,
            rots,
            (c.friction, c.torsion_radius, rect),
            share_max * weight,
            weight,
        )
        if not ok:
            raise ValueError(
                f"no contact wrench split within the limits at t = {ti:.3f} s of the "
                f"double support ({message})"
            )
        tau = qfrc[robot.leg_dofs] - jac[:, robot.leg_dofs].T @ w
        taus.append(tau)
        wr = w.reshape(2, 6)
        wrenches.append(wr)
        # The COP of both feet (a point on the floor, z = 0 at the soles).
        f = wr[:, :3].sum(0)
        n = sum(wr[k, 3:] + np.cross(feet[s][0], wr[k, :3]) for k, s in enumerate(SIDES))
        zmps.append(np.array([-n[1] / f[2], n[0] / f[2]]))
        mujoco.mj_jacSubtreeCom(m, d, jc, body)
        coms.append(d.subtree_com[body].copy())
        com_vels.append(jc @ qvel[i])
        shares.append(wr[1, 2] / f[2])
    taus = np.array(taus)
    power = np.maximum(taus * qvel[:, robot.leg_dofs], 0.0).sum(1)
    cost = float(np.sum(power[:-1] * np.diff(t)))
    return WeightShift(
        t=t,
        qpos=qpos,
        qvel=qvel,
        qacc=qacc,
        tau=taus,
        wrench=np.array(wrenches),
        zmp=np.array(zmps),
        com=np.array(coms),
        com_vel=np.array(com_vels),
        share=np.array(shares),
        cost=cost,
        into_standing=into_standing,
    )


def check(robot: Robot, ws: WeightShift, constraints: Constraints = Constraints()) -> dict:
    """Re-check a phase with MuJoCo C: the equations of motion with both feet's Jacobians
    (mj_inverse, mj_jac), both soles on their footprints, the joint limits, the contact limits.
    Returns the worst residual of each, in its unit."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ws.qpos[0]
    mujoco.mj_kinematics(m, d)
    feet = _footprints(m, d, robot)
    dyn, foot, cop, fric, unil = 0.0, 0.0, 0.0, 0.0, 0.0
    c = constraints
    rear, front, half = robot.sole_rect
    for i in range(len(ws.t)):
        d.qpos[:], d.qvel[:], d.qacc[:] = ws.qpos[i], ws.qvel[i], ws.qacc[i]
        mujoco.mj_inverse(m, d)
        gen = np.zeros(m.nv)
        gen[robot.leg_dofs] = ws.tau[i]
        for k, s in enumerate(SIDES):
            gen += _sole_jac(m, d, robot, s).T @ ws.wrench[i, k]
            pos, rot = _sole(m, d, robot, s)
            foot = max(foot, np.abs(pos - feet[s][0]).max(), np.abs(rot - feet[s][1]).max())
            f, n = rot.T @ ws.wrench[i, k, :3], rot.T @ ws.wrench[i, k, 3:]
            fz = f[2]
            unil = max(unil, -fz)
            shear = np.hypot(f[0], f[1])
            fric = max(fric, shear + abs(n[2]) / c.torsion_radius - c.friction * fz)
            if fz > 1e-6 * robot.mass * G:
                cx, cy = -n[1] / fz, n[0] / fz
                cop = max(cop, cx - (front - c.zmp_margin), -(rear - c.zmp_margin) - cx)
                cop = max(cop, abs(cy) - (half - c.zmp_margin))
        dyn = max(dyn, np.abs(gen - d.qfrc_inverse - friction_qfrc(robot, ws.qvel[i])).max())
    q = ws.qpos[:, robot.leg_qpos]
    qd = ws.qvel[:, robot.leg_dofs]
    lo, hi = robot.angle_limit.T
    tlo, thi = robot.torque_limit.T
    return {
        "dynamics_residual": float(dyn),  # N or N m, against mj_inverse
        "sole_pose_error": float(foot),  # m or rad, both soles on their footprints
        "angle_limit_excess": float(max(0.0, (q - hi).max(), (lo - q).max())),  # rad
        "speed_limit_excess": float(max(0.0, (np.abs(qd) - robot.speed_limit).max())),
        "torque_limit_excess": float(max(0.0, (ws.tau - thi).max(), (tlo - ws.tau).max())),
        "unilateral_excess": float(max(0.0, unil)),  # N
        "friction_excess": float(max(0.0, fric)),  # N
        "cop_excess": float(max(0.0, cop)),  # m
    }


def for_walk(
    robot: Robot,
    start: dict,
    stop: dict,
    duration: float,
    constraints: Constraints = Constraints(),
    times: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
) -> tuple[WeightShift, WeightShift]:
    """The two weight shifts of a stand-to-stand walk, each ``duration`` s, in the frames of
    the steps they join: from standing (both soles where the start step's first sample has
    them, the COM over the midpoint between them) into the start step's first pose, and from
    the stop step's last pose back to standing (the COM over the midpoint of its soles).
    ``start``, ``stop``: best.npz-like plans of the start and stop steps (at rest at those ends);
    ``times``: where to sample each phase (`plan_weight_shift`; default 101 uniform samples).
    """
    m = robot.mj_model
    d = mujoco.MjData(m)
    out = []
    for q, into_standing, at in (
        (start["qpos"][0], False, times[0]),
        (stop["qpos"][-1], True, times[1]),
    ):
        q = np.asarray(q, float)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        feet = _footprints(m, d, robot)
        standing = standing_pose(robot, q, feet, 0.5 * (feet["left"][0] + feet["right"][0])[:2])
        ends = (q, standing) if into_standing else (standing, q)
        out.append(
            plan_weight_shift(
                robot,
                *ends,
                duration,
                into_standing=into_standing,
                constraints=constraints,
                times=at,
            )
        )
    return out[0], out[1]
