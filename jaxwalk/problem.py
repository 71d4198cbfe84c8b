"""The optimisation problem of section III: exact cost (eq. 5), constraint groups at via points.

One step, left stance, swing right sole from (-l, -w, 0) to (+l, -w, 0) (problem.md). The decision
vector is the free control points of the periodic gait (eq. 19), 12 x (Np - 3). Every constraint
group is evaluated in its own unit (`groups`), and separately scaled for the optimiser (`nlp`).
The smooth surrogate of the cost lives only in `nlp`; every reported cost is `exact_cost`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import dynamics as dyn
from jaxwalk import kinematics as kin
from jaxwalk import spatial as sp
from jaxwalk import spline
from jaxwalk.config import CaseConfig
from jaxwalk.robot import Robot

STANCE, SWING = "left", "right"

# name: (kind, unit, optimiser scale). Scaled by these, a violation of the solver's feas_tol
# (1e-2) is at most 1e-3 in the group's own unit, except torque and friction whose bounds are
# tightened by scale * feas_tol inside the optimiser so that the true bound still holds.
GROUPS = {
    "swing_position": ("eq", "m", 0.01),
    "swing_orientation": ("eq", "rad", 0.1),
    "swing_velocity": ("eq", "m/s", 0.1),
    "swing_angular_velocity": ("eq", "rad/s", 0.1),
    "joint_angle": ("in", "rad", 0.1),
    "joint_speed": ("in", "rad/s", 0.1),
    "joint_torque": ("in", "N m", 10.0),
    "self_collision": ("in", "m", 0.01),
    "floor": ("in", "m", 0.01),
    "friction": ("in", "N", 50.0),
    "zmp": ("in", "m", 0.01),
}
FEAS_TOL = 1e-2  # scaled, see GROUPS
TIGHTEN = {"joint_torque", "friction"}
POWER_SMOOTHING = 0.1  # W: surrogate max(0, P) ~ (P + sqrt(P^2 + eps^2)) / 2


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A resolved case: static sizes, limits and precomputed spline bases (numpy).

    Hashable by identity, so it can be a static argument of jit.
    """

    robot: Robot
    case: CaseConfig
    via_t: np.ndarray  # (Nv,) s
    via_basis: np.ndarray  # (3, Np, Nv)
    dense_t: np.ndarray  # (K,) s
    dense_basis: np.ndarray  # (3, Np, K)
    angle_limit: np.ndarray  # (12, 2) rad
    speed_limit: np.ndarray  # (12,) rad/s
    torque_limit: np.ndarray  # (12, 2) N m
    start: np.ndarray  # (3,) swing sole target at t = 0, m
    end: np.ndarray  # (3,) swing sole target at t = t_f, m

    @property
    def n_ctrl(self) -> int:
        return self.case.n_ctrl

    @property
    def n_free(self) -> int:
        return 12 * spline.n_free(self.case.n_ctrl)

    def ctrl(self, x):
        """Full control points (..., 12, Np) from the decision vector (..., 12 * (Np - 3))."""
        x = jnp.asarray(x)
        free = x.reshape(x.shape[:-1] + (12, self.n_ctrl - 3))
        return spline.periodic_ctrl(free, self.robot.mirror_index, self.robot.mirror_sign)

    def x_of(self, ctrl):
        """Decision vector of full control points (inverse of `ctrl`)."""
        free = spline.periodic_free(ctrl)
        return free.reshape(free.shape[:-2] + (-1,))


def make_problem(robot: Robot, case: CaseConfig) -> Problem:
    if not case.periodic:
        raise NotImplementedError("only the periodic gait (periodic = true) is searched so far")
    c = case.constraints
    angle = robot.angle_limit.copy()
    if c.knee_range is not None:
        for k, n in enumerate(robot.leg_joints):
            if "knee" in n:
                angle[k] = c.knee_range
    tf = case.step_time
    via_t = np.linspace(0.0, tf, case.n_via)
    dense_t = np.linspace(0.0, tf, case.solver.cost_samples)
    return Problem(
        robot=robot,
        case=case,
        via_t=via_t,
        via_basis=spline.basis(case.n_ctrl, via_t, tf),
        dense_t=dense_t,
        dense_basis=spline.basis(case.n_ctrl, dense_t, tf),
        angle_limit=angle,
        speed_limit=robot.speed_limit * c.speed_scale,
        torque_limit=robot.torque_limit * c.torque_scale,
        start=np.array([-case.stride, -case.width, 0.0]),
        end=np.array([case.stride, -case.width, 0.0]),
    )


class StepEval(NamedTuple):
    """Everything the constraints and the cost need at K sample times (..., K)."""

    q: jax.Array  # (..., K, 12)
    qd: jax.Array
    tau: jax.Array  # (..., K, 12) N m
    force: tuple  # 3 x (..., K) N, stance sole, world
    moment: tuple  # 3 x (..., K) N m about the stance sole point
    swing_pos: tuple  # 3 x (..., K) m
    swing_rot: tuple  # 3 x 3 x (..., K)
    swing_vel: tuple
    swing_omega: tuple
    corners: list  # C x (3 x (..., K)) swing sole outline points, world
    knee_distance: jax.Array  # (..., K) m
    ankle_distance: jax.Array
    com: tuple


def evaluate(problem: Problem, ctrl, basis) -> StepEval:
    """Spline -> kinematics -> dynamics at the sample times of `basis` (3, Np, K)."""
    robot = problem.robot
    q, qd, qdd = spline.evaluate(ctrl, basis)
    qs = [kin.unstack(x) for x in (q, qd, qdd)]
    bodies, motions = kin.walk_tree(robot, STANCE, *qs)
    tau, (force, moment) = dyn.joint_torques_and_wrench(robot, STANCE, bodies, motions, *qs)
    sole = robot.sole[SWING]
    foot = bodies[sole.body]
    rot = sp.matmul(foot.rot, sp.mconst(sole.rot))
    pos, vel, _ = kin.point_state(foot, sole.offset)
    corners = [kin.point_state(foot, sole.offset + sole.rot @ c)[0] for c in robot.sole_corners]

    def dist(a, b):
        pa = kin.point_state(bodies[robot.collision[a].body], robot.collision[a].offset)[0]
        pb = kin.point_state(bodies[robot.collision[b].body], robot.collision[b].offset)[0]
        d = sp.vsub(pa, pb)
        return jnp.sqrt(sp.dot(d, d))

    return StepEval(
        q=q,
        qd=qd,
        tau=sp.stack(tau),
        force=force,
        moment=moment,
        swing_pos=pos,
        swing_rot=rot,
        swing_vel=vel,
        swing_omega=foot.omega,
        corners=corners,
        knee_distance=dist("left_knee", "right_knee"),
        ankle_distance=dist("left_ankle", "right_ankle"),
        com=kin.com_of(robot, bodies),
    )


def virtual_floor(problem: Problem, x, y):
    """Height f(x, y) of the virtual floor (eq. 12), m: 0 on the start and end footprints of the
    swing sole (grown by footprint_margin), floor_clearance elsewhere, linear ramps between."""
    c = problem.case.constraints
    rear, front, hw = problem.robot.sole_rect
    m = c.footprint_margin
    d = None
    for cx in (float(problem.start[0]), float(problem.end[0])):
        dx = jnp.maximum(jnp.maximum(cx - rear - m - x, x - cx - front - m), 0.0)
        dy = jnp.maximum(jnp.abs(y + problem.case.width) - hw - m, 0.0)
        di = jnp.sqrt(dx * dx + dy * dy + 1e-12) - 1e-6
        d = di if d is None else jnp.minimum(d, di)
    return c.floor_clearance * jnp.clip(d / c.floor_ramp, 0.0, 1.0)


def _orientation_error(rot):
    return (
        0.5 * sp.sub(rot[2][1], rot[1][2]),
        0.5 * sp.sub(rot[0][2], rot[2][0]),
        0.5 * sp.sub(rot[1][0], rot[0][1]),
    )


def groups(problem: Problem, ev: StepEval, tighten: dict | None = None) -> dict:
    """Constraint values by group, each in its own unit: eq groups = 0, in groups <= 0.

    Args:
      tighten: optional {group: amount} by which the inequality bounds are tightened.

    Returns:
      {name: (..., n) array}.
    """
    t = tighten or {}
    c = problem.case.constraints
    rob = problem.robot
    out = {}

    def at(v, k):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(x)[..., k], ev.q.shape[:-2]) for x in v], -1)

    ends = [(0, problem.start), (-1, problem.end)]
    out["swing_position"] = jnp.concatenate(
        [at(sp.vsub(ev.swing_pos, sp.vconst(p)), k) for k, p in ends], -1
    )
    err = _orientation_error(ev.swing_rot)
    out["swing_orientation"] = jnp.concatenate([at(err, k) for k, _ in ends], -1)
    out["swing_velocity"] = jnp.concatenate([at(ev.swing_vel, k) for k, _ in ends], -1)
    out["swing_angular_velocity"] = jnp.concatenate([at(ev.swing_omega, k) for k, _ in ends], -1)

    def row(a):  # (12,) constant shaped to broadcast against (..., K, 12)
        return jnp.asarray(a, ev.q.dtype).reshape((1,) * (ev.q.ndim - 1) + (-1,))

    lo, hi = (row(a) for a in problem.angle_limit.T)
    out["joint_angle"] = jnp.concatenate([ev.q - hi, lo - ev.q], -1).reshape(
        ev.q.shape[:-2] + (-1,)
    )
    vmax = row(problem.speed_limit)
    out["joint_speed"] = jnp.concatenate([ev.qd - vmax, -vmax - ev.qd], -1).reshape(
        ev.q.shape[:-2] + (-1,)
    )
    tlo, thi = (row(a) for a in problem.torque_limit.T)
    tt = t.get("joint_torque", 0.0)
    out["joint_torque"] = jnp.concatenate([ev.tau - thi + tt, tlo - ev.tau + tt], -1).reshape(
        ev.q.shape[:-2] + (-1,)
    )
    out["self_collision"] = jnp.concatenate(
        [c.knee_distance - ev.knee_distance, c.ankle_distance - ev.ankle_distance], -1
    )
    floor = [virtual_floor(problem, p[0], p[1]) - p[2] for p in ev.corners]
    out["floor"] = jnp.concatenate(floor, -1)
    fx, fy, fz = ev.force
    tz = ev.moment[2]
    shear = jnp.sqrt(fx * fx + fy * fy + 1e-6)
    ft = t.get("friction", 0.0)
    out["friction"] = jnp.concatenate(
        [
            shear + tz / c.torsion_radius - c.friction * fz + ft,
            shear - tz / c.torsion_radius - c.friction * fz + ft,
        ],
        -1,
    )
    rear, front, hw = rob.sole_rect
    mz = c.zmp_margin
    fzs = jnp.maximum(fz, 1.0)  # the friction cone keeps F_z > 0; guard the division
    zx, zy = -ev.moment[1] / fzs, ev.moment[0] / fzs
    out["zmp"] = jnp.concatenate(
        [zx - (front - mz), (-rear + mz) - zx, zy - (hw - mz), -(hw - mz) - zy], -1
    )
    return out


def _trapezoid(t: np.ndarray) -> np.ndarray:
    w = np.zeros_like(t)
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def energy(ev: StepEval, t: np.ndarray, smoothing: float = 0.0):
    """Positive mechanical work (eq. 5), J: sum_i integral max(0, qd_i tau_i) dt on samples t."""
    p = ev.qd * ev.tau
    pos = jnp.maximum(p, 0.0) if smoothing == 0 else 0.5 * (p + jnp.sqrt(p * p + smoothing**2))
    w = jnp.asarray(_trapezoid(t), p.dtype)
    return jnp.einsum("...kj,k->...", pos, w)


def exact_cost(problem: Problem, ctrl):
    """The exact eq. 5 on the dense grid (cost_samples per step), J."""
    ev = evaluate(problem, ctrl, problem.dense_basis)
    return energy(ev, problem.dense_t)


def nlp(problem: Problem):
    """The scaled NLP for the solver: fun(x) -> (surrogate cost, c_eq, c_in), one start."""
    tighten = {g: GROUPS[g][2] * FEAS_TOL for g in TIGHTEN}
    # The surrogate is scaled so that a typical gait (tens of J) is O(1) against O(1) violations.
    cost_scale = 10.0

    def fun(x, args=None):
        ev = evaluate(problem, problem.ctrl(x), problem.via_basis)
        f = energy(ev, problem.via_t, POWER_SMOOTHING) / cost_scale
        g = groups(problem, ev, tighten)
        eq = jnp.concatenate([g[n] / GROUPS[n][2] for n in GROUPS if GROUPS[n][0] == "eq"], -1)
        ineq = jnp.concatenate([g[n] / GROUPS[n][2] for n in GROUPS if GROUPS[n][0] == "in"], -1)
        return f, eq, ineq

    return fun


def violations(problem: Problem, ctrl, basis=None) -> dict:
    """Largest violation of every group in its own unit (>= 0), at the via points by default."""
    ev = evaluate(problem, ctrl, problem.via_basis if basis is None else basis)
    g = groups(problem, ev)
    return {
        n: (jnp.max(jnp.abs(v), -1) if GROUPS[n][0] == "eq" else jnp.maximum(jnp.max(v, -1), 0.0))
        for n, v in g.items()
    }


def margins(problem: Problem, ctrl) -> dict:
    """Smallest margin (distance to the bound, own unit; < 0 is a violation) of every group."""
    ev = evaluate(problem, ctrl, problem.via_basis)
    return {
        n: (-jnp.max(jnp.abs(v), -1) if GROUPS[n][0] == "eq" else -jnp.max(v, -1))
        for n, v in groups(problem, ev).items()
    }
