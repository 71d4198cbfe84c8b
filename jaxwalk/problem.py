"""The optimisation problem of section III: exact cost (eq. 5), constraint groups at via points.

One step, left stance, swing right sole from (-l, -w, 0) to (+l, -w, 0) (problem.md). The decision
vector is the free control points of the periodic gait (eq. 19), 12 x (Np - 3), or of a
fixed-configuration step (IV-B): per joint the Np - 6 interior control points, and the angle at
each boundary whose angles the case leaves free. Every constraint
group is evaluated in its own unit (`groups`), and separately scaled for the optimiser (`nlp`).
The smooth surrogate of the cost lives only in `nlp`; every reported cost is `exact_cost`.
"""

from __future__ import annotations

import dataclasses
import functools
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


class Layout(NamedTuple):
    """What a compiled search is specialised to besides the robot: the sizes, and which rows
    exist. Equal layouts (and the same robot) share one compiled program whatever the gait."""

    periodic: bool
    n_ctrl: int  # Np
    n_via: int
    n_dense: int  # cost samples of the exact eq. 5
    first_sample: int  # 1: the t = 0 rows of the kinematic groups are left out (`_first_sample`)
    free_q: tuple[bool, bool]  # fixed step: the angles at t = 0 / t_f are decision variables
    moving: tuple[bool, bool]  # fixed step: the joint rates given at t = 0 / t_f are not all 0
    rest: tuple[bool, bool]  # fixed step: the rates and accelerations given there are all 0


class Bounds(NamedTuple):
    """The case's constraint settings that enter the constraint values (config.Constraints)."""

    knee_distance: jax.Array
    ankle_distance: jax.Array
    floor_clearance: jax.Array
    floor_ramp: jax.Array
    footprint_margin: jax.Array
    friction: jax.Array
    torsion_radius: jax.Array
    zmp_margin: jax.Array


class Gait(NamedTuple):
    """Every number of a case that a compiled search reads: arrays, traced, never constants of
    the program (numpy on the host; leaves of the Problem pytree)."""

    step_time: jax.Array  # () s
    width: jax.Array  # () m
    start: jax.Array  # (3,) swing sole target at t = 0, m
    end: jax.Array  # (3,) swing sole target at t = t_f, m
    angle_limit: jax.Array  # (12, 2) rad
    speed_limit: jax.Array  # (12,) rad/s
    torque_limit: jax.Array  # (12, 2) N m
    via_t: jax.Array  # (Nv,) s
    via_basis: jax.Array  # (3, Np, Nv)
    dense_t: jax.Array  # (K,) s
    dense_basis: jax.Array  # (3, Np, K)
    bounds: Bounds
    # fixed-configuration step: (q, qd, qdd) at t = 0 and t_f, (2, 3, 12); NaN angles are free
    boundary: jax.Array | None


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A resolved case: the robot and the layout (static), the gait's numbers (traced).

    A pytree: its leaves are `gait`'s arrays, and its structure is (robot, layout), so that a
    jitted function of a Problem compiles once per robot and layout, not once per case.
    `case` is the configuration it was made from, for the host only: inside a compiled function
    it is None, so that nothing traced can read a gait number as a constant. Hashable by identity,
    so it can also be a static argument of jit (the initial guesses, which compute the start
    boxes on the host).
    """

    robot: Robot
    layout: Layout
    gait: Gait
    case: CaseConfig | None = None

    def tree_flatten(self):
        return (self.gait,), (self.robot, self.layout)

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(aux[0], aux[1], children[0])

    def astype(self, dtype) -> Problem:
        """The same problem with its floating gait numbers in dtype (the search's)."""
        gait = jax.tree.map(lambda a: jnp.asarray(a, dtype), self.gait)
        return Problem(self.robot, self.layout, gait, self.case)

    @property
    def n_ctrl(self) -> int:
        return self.layout.n_ctrl

    @property
    def periodic(self) -> bool:
        return self.layout.periodic

    @property
    def free_q(self) -> tuple[bool, bool]:
        """Whether the angles at t = 0 and at t_f are decision variables (fixed step only)."""
        return self.layout.free_q

    via_t = property(lambda self: self.gait.via_t)
    via_basis = property(lambda self: self.gait.via_basis)
    dense_t = property(lambda self: self.gait.dense_t)
    dense_basis = property(lambda self: self.gait.dense_basis)
    angle_limit = property(lambda self: self.gait.angle_limit)
    speed_limit = property(lambda self: self.gait.speed_limit)
    torque_limit = property(lambda self: self.gait.torque_limit)
    start = property(lambda self: self.gait.start)
    end = property(lambda self: self.gait.end)
    boundary = property(lambda self: self.gait.boundary)

    @property
    def n_free(self) -> int:
        if self.periodic:
            return 12 * spline.n_free(self.n_ctrl)
        return 12 * (spline.n_free(self.n_ctrl, periodic=False) + sum(self.free_q))

    def ctrl(self, x):
        """Full control points (..., 12, Np) from the decision vector (..., n_free).

        Linear for the periodic step; affine for a fixed one (`ctrl_linear` plus the control
        points the given boundary states fix)."""
        if self.periodic:
            return self.ctrl_linear(x)
        x = jnp.asarray(x)
        bnd = jnp.asarray(self.boundary, x.dtype)
        shape = x.shape[:-1] + (12,)
        ends = []
        for b, free_q in enumerate(self.free_q):  # the given part: rates, and angles not free
            q = jnp.zeros(shape, x.dtype) if free_q else jnp.broadcast_to(bnd[b, 0], shape)
            qd, qdd = (jnp.broadcast_to(bnd[b, i], shape) for i in (1, 2))
            ends.append(spline.boundary_ctrl(q, qd, qdd, self.n_ctrl, self.gait.step_time))
        inner = jnp.zeros(x.shape[:-1] + (12, self.n_ctrl - 6), x.dtype)
        return self.ctrl_linear(x) + jnp.concatenate([ends[0], inner, ends[1]], -1)

    def ctrl_linear(self, x):
        """The linear part of `ctrl` (all of it for the periodic step): what derivatives and
        transposes act on. It does not depend on the gait's numbers: a free boundary angle q
        is the three control points (q, q, q)."""
        x = jnp.asarray(x)
        if self.periodic:
            free = x.reshape(x.shape[:-1] + (12, self.n_ctrl - 3))
            return spline.periodic_ctrl(free, self.robot.mirror_index, self.robot.mirror_sign)
        k = self.n_free // 12
        free = x.reshape(x.shape[:-1] + (12, k))
        start_free, end_free = self.free_q
        zero = jnp.zeros(x.shape[:-1] + (12, 3), x.dtype)
        head = jnp.repeat(free[..., :1], 3, -1) if start_free else zero
        tail = jnp.repeat(free[..., -1:], 3, -1) if end_free else zero
        inner = free[..., int(start_free) : k - int(end_free)]
        return jnp.concatenate([head, inner, tail], -1)

    def x_of(self, ctrl):
        """Decision vector of full control points (inverse of `ctrl`)."""
        if self.periodic:
            free = spline.periodic_free(ctrl)
            return free.reshape(free.shape[:-2] + (-1,))
        ctrl = jnp.asarray(ctrl)
        parts = [ctrl[..., 3:-3]]
        start_free, end_free = self.free_q
        n, tf = self.n_ctrl, self.gait.step_time
        if start_free:
            parts.insert(0, spline.boundary_state(ctrl[..., :3], n, tf)[0][..., None])
        if end_free:
            parts.append(spline.boundary_state(ctrl[..., -3:], n, tf)[0][..., None])
        free = jnp.concatenate(parts, -1)
        return free.reshape(free.shape[:-2] + (-1,))


def _boundary(case: CaseConfig) -> np.ndarray | None:
    """(2, 3, 12) boundary states of a fixed-configuration step (NaN: free angles), else None."""
    if case.periodic:
        return None
    out = np.zeros((2, 3, 12))
    for b, st in enumerate((case.start_state, case.end_state)):
        out[b, 0] = np.nan if st.q is None else np.asarray(st.q)
        out[b, 1], out[b, 2] = st.qd, st.qdd
    return out


def make_problem(robot: Robot, case: CaseConfig) -> Problem:
    c = case.constraints
    angle = robot.angle_limit.copy()
    if c.knee_range is not None:
        for k, n in enumerate(robot.leg_joints):
            if "knee" in n:
                angle[k] = c.knee_range
    tf = float(case.step_time)
    scale = spline.time_scale(case.n_ctrl, tf)[:, None, None]
    via_s = np.linspace(0.0, 1.0, case.n_via)
    dense_s = np.linspace(0.0, 1.0, case.solver.cost_samples)
    boundary = _boundary(case)
    speed = robot.speed_limit * c.speed_scale
    free_q = (False, False)
    moving = rest = (False, False)
    if boundary is not None:
        free_q = tuple(bool(np.isnan(boundary[b, 0]).any()) for b in (0, 1))
        moving = tuple(bool(boundary[b, 1].any()) for b in (0, 1))
        rest = tuple(not (boundary[b, 1].any() or boundary[b, 2].any()) for b in (0, 1))
    f = np.float64
    gait = Gait(
        step_time=f(tf),
        width=f(case.width),
        start=np.array([case.swing_x()[0], -case.width, 0.0]),
        end=np.array([case.swing_x()[1], -case.width, 0.0]),
        angle_limit=angle,
        speed_limit=speed,
        torque_limit=robot.torque_limit * c.torque_scale,
        via_t=via_s * tf,
        via_basis=spline.unit_basis(case.n_ctrl, via_s) * scale,
        dense_t=dense_s * tf,
        dense_basis=spline.unit_basis(case.n_ctrl, dense_s) * scale,
        bounds=Bounds(*(f(getattr(c, k)) for k in Bounds._fields)),
        boundary=boundary,
    )
    layout = Layout(
        periodic=bool(case.periodic),
        n_ctrl=int(case.n_ctrl),
        n_via=int(case.n_via),
        n_dense=int(case.solver.cost_samples),
        first_sample=_first_sample(robot, case.periodic, angle, speed),
        free_q=free_q,
        moving=moving,
        rest=rest,
    )
    return Problem(robot=robot, layout=layout, gait=gait, case=case)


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
    return evaluate_states(problem, *spline.evaluate(ctrl, basis))


def evaluate_states(problem: Problem, q, qd, qdd) -> StepEval:
    """Kinematics -> dynamics of joint states q, qd, qdd, each (..., K, 12)."""
    robot = problem.robot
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
    swing sole (grown by footprint_margin), floor_clearance elsewhere, ramps of floor_ramp
    between them.

    The ramp is the cubic smoothstep 3u^2 - 2u^3 of the distance u (in ramp lengths) from the
    footprint, not a straight line: a linear ramp has kinks where it meets the footprint and the
    plateau, and the optimal swing foot leaves and reaches its footprint with a corner exactly
    on that kink, where no multiplier satisfies the KKT conditions (measured: active floor rows
    with multipliers of 0.4 at u = 0, stationarity stuck at 1e-3). The smoothstep has zero slope
    at both ends, so f is continuously differentiable; it reaches the same heights at the same
    distances.
    """
    c = problem.gait.bounds
    rear, front, hw = problem.robot.sole_rect
    m = c.footprint_margin
    d = None
    for cx in (problem.start[0], problem.end[0]):
        dx = jnp.maximum(jnp.maximum(cx - rear - m - x, x - cx - front - m), 0.0)
        dy = jnp.maximum(jnp.abs(y + problem.gait.width) - hw - m, 0.0)
        di = jnp.sqrt(dx * dx + dy * dy + 1e-12) - 1e-6
        d = di if d is None else jnp.minimum(d, di)
    u = jnp.clip(d / c.floor_ramp, 0.0, 1.0)
    return c.floor_clearance * u * u * (3.0 - 2.0 * u)


def _first_sample(robot: Robot, periodic: bool, angle_limit, speed_limit) -> int:
    """1 where the t = 0 rows of the kinematic groups (angle, speed, self-collision) are mirror
    copies of the t_f rows and are left out: periodic gait, limits symmetric under mirroring."""
    if not periodic:
        return 0
    m, sgn = robot.mirror_index, robot.mirror_sign
    lo, hi = np.asarray(angle_limit).T
    mlo = np.where(sgn > 0, lo[m], -hi[m])
    mhi = np.where(sgn > 0, hi[m], -lo[m])
    sym = np.allclose(mlo, lo) and np.allclose(mhi, hi)
    return int(sym and np.allclose(speed_limit[m], speed_limit))


def _orientation_error(rot):
    return (
        0.5 * sp.sub(rot[2][1], rot[1][2]),
        0.5 * sp.sub(rot[0][2], rot[2][0]),
        0.5 * sp.sub(rot[1][0], rot[0][1]),
    )


def group_blocks(
    problem: Problem, ev: StepEval, tighten: dict | None = None, samples: dict | None = None
) -> dict:
    """Constraint values by group and sample, each in its own unit: eq = 0, in <= 0.

    Every row depends on the state at one sample only, which is what makes the Jacobian cheap
    (`nlp_jacobian`): a group's block is (..., K_g, r), r rows at each of the K_g samples
    `group_samples` lists for it.

    Args:
      tighten: optional {group: amount} by which the inequality bounds are tightened.

    Returns:
      {name: (..., K_g, r) array}.
    """
    t = tighten or {}
    c = problem.gait.bounds
    rob = problem.robot
    n = ev.q.shape[-2]
    batch = ev.q.shape[:-2]
    smp = group_samples(problem, n) if samples is None else samples
    pose, vel, kin_s, speed_s, inner = (
        _slice(smp[g])
        for g in ("swing_position", "swing_velocity", "joint_angle", "joint_speed", "floor")
    )

    def take(a, g):  # (..., n, r) -> the group's samples (..., K_g, r)
        idx = _slice(smp[g])
        return a if isinstance(idx, slice) and idx == slice(0, n) else a[..., idx, :]

    target = jnp.asarray(
        [problem.end if k == n - 1 else problem.start for k in smp["swing_position"]], ev.q.dtype
    ).reshape(-1, 3)

    def at(v, k):  # 3-tuple of (..., K) -> (..., len(k), 3)
        return jnp.stack([jnp.broadcast_to(jnp.asarray(x), batch + (n,))[..., k] for x in v], -1)

    out = {}
    out["swing_position"] = at(ev.swing_pos, pose) - target.reshape(
        (1,) * len(batch) + target.shape
    )
    out["swing_orientation"] = at(_orientation_error(ev.swing_rot), pose)
    out["swing_velocity"] = at(ev.swing_vel, vel)
    out["swing_angular_velocity"] = at(ev.swing_omega, vel)

    def row(a):  # (12,) constant shaped to broadcast against (..., K, 12)
        return jnp.asarray(a, ev.q.dtype).reshape((1,) * (ev.q.ndim - 1) + (-1,))

    lo, hi = (row(a) for a in problem.angle_limit.T)
    q, qd = ev.q[..., kin_s, :], ev.qd[..., speed_s, :]
    out["joint_angle"] = jnp.concatenate([q - hi, lo - q], -1)
    vmax = row(problem.speed_limit)
    out["joint_speed"] = jnp.concatenate([qd - vmax, -vmax - qd], -1)
    tlo, thi = (row(a) for a in problem.torque_limit.T)
    tt = t.get("joint_torque", 0.0)
    out["joint_torque"] = take(
        jnp.concatenate([ev.tau - thi + tt, tlo - ev.tau + tt], -1), "joint_torque"
    )
    out["self_collision"] = jnp.stack(
        [c.knee_distance - ev.knee_distance, c.ankle_distance - ev.ankle_distance], -1
    )[..., kin_s, :]
    floor = [virtual_floor(problem, p[0], p[1]) - p[2] for p in ev.corners]
    out["floor"] = jnp.stack(floor, -1)[..., inner, :]
    fx, fy, fz = ev.force
    tz = ev.moment[2]
    shear = jnp.sqrt(fx * fx + fy * fy + 1e-6)
    ft = t.get("friction", 0.0)
    out["friction"] = take(
        jnp.stack(
            [
                shear + tz / c.torsion_radius - c.friction * fz + ft,
                shear - tz / c.torsion_radius - c.friction * fz + ft,
            ],
            -1,
        ),
        "friction",
    )
    mz = c.zmp_margin
    fzs = jnp.maximum(fz, 1.0)  # the friction cone keeps F_z > 0; guard the division
    zx, zy = -ev.moment[1] / fzs, ev.moment[0] / fzs
    out["zmp"] = take(
        jnp.stack(
            [_halfplane_row(nx, ny, b - mz, zx, zy) for nx, ny, b in rob.sole_halfplanes], -1
        ),
        "zmp",
    )
    return out


def boundary_errors(problem: Problem, tol: float) -> list[tuple[str, str, float]]:
    """What the given boundary states of a fixed step break on their own, where no decision
    variable can repair it: [(key, group, violation in the group's unit > tol)].

    Given angles fix the swing pose and every row at their boundary (the pose and velocity rows
    are left out of the NLP there, `group_samples`); given rates fix the speed rows.
    """
    if problem.periodic:
        return []
    n = len(problem.via_t)
    out = []
    for b, key in ((0, "start_state"), (1, "end_state")):
        qd = problem.boundary[b, 1]
        if not problem.free_q[b]:
            st = [np.tile(problem.boundary[b, i], (n, 1)) for i in range(3)]
            ev = evaluate_states(problem, *(jnp.asarray(a) for a in st))
            target = problem.start if b == 0 else problem.end
            pose = {
                "swing_position": np.asarray(sp.stack(ev.swing_pos))[0] - target,
                "swing_orientation": np.asarray(sp.stack(_orientation_error(ev.swing_rot)))[0],
                "swing_velocity": np.asarray(sp.stack(ev.swing_vel))[0],
                "swing_angular_velocity": np.asarray(sp.stack(ev.swing_omega))[0],
            }
            for g, v in pose.items():
                out.append((f"{key}.q", g, float(np.abs(v).max())))
            blocks = group_blocks(problem, ev, samples={g: np.arange(n) for g in GROUPS})
            for g in (
                "joint_angle",
                "joint_speed",
                "joint_torque",
                "self_collision",
                "friction",
                "zmp",
            ):
                out.append((f"{key}.q", g, float(np.max(np.asarray(blocks[g])[0]))))
        else:
            over = np.abs(qd) - problem.speed_limit
            out.append((f"{key}.qd", "joint_speed", float(over.max())))
    return [(k, g, v) for k, g, v in out if v > tol]


def _halfplane_row(nx: float, ny: float, b: float, zx, zy):
    """nx zx + ny zy - b for constants nx, ny, b, without multiplications by 0 and +-1: the
    rectangle's rows stay the plain differences they were, bit for bit."""
    terms = [z if n == 1.0 else -z if n == -1.0 else n * z for n, z in ((nx, zx), (ny, zy)) if n]
    row = terms[0] if len(terms) == 1 else terms[0] + terms[1]
    return row - b


def groups(problem: Problem, ev: StepEval, tighten: dict | None = None) -> dict:
    """Constraint values by group, each in its own unit: eq groups = 0, in groups <= 0.

    Returns:
      {name: (..., n) array}, rows ordered sample by sample (`row_samples` says which).
    """
    return {
        g: blk.reshape(blk.shape[:-2] + (-1,))
        for g, blk in group_blocks(problem, ev, tighten).items()
    }


def _slice(idx: np.ndarray):
    """The samples of `group_samples` as an index: a slice where they are a contiguous range."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def group_samples(problem: Problem, n: int) -> dict:
    """{group: (K_g,) int}: the samples (of n from t = 0 to t_f) each group is enforced at."""
    every = np.arange(n)
    # The t = 0 rows of the kinematic groups are mirror copies of the t_f rows when the limits are
    # symmetric (q(0) = M q(t_f)); leaving them out keeps the constraint Jacobian full rank.
    kin_s = every[problem.layout.first_sample :]
    # Under the periodic parameterisation the swing pose at t = 0 is the mirror image of the one at
    # t_f, so its rows would duplicate the t_f rows (the equality Jacobian would have rank 12 of
    # 24); only t_f is constrained. A fixed step constrains the swing pose only at a boundary
    # whose angles are free (given angles fix it: constant rows, checked by `boundary_errors`),
    # and the swing velocity only where the joint rates given there are not all zero (with zero
    # rates it is zero whatever the angles).
    # Not at the ends: there the sole lies flat on its footprint (where f = 0) by the equality
    # constraints, so these rows would be identically active and dependent on them.
    inner = every[1:-1]
    if problem.periodic:
        pose = vel = np.array([n - 1])
        out = {g: pose for g in GROUPS if g.startswith("swing_")}
        out.update(joint_angle=kin_s, joint_speed=kin_s, joint_torque=every, self_collision=kin_s)
        out.update(floor=inner, friction=every, zmp=every)
        return out
    # A fixed step leaves out the rows no decision variable changes (constant rows, zero in the
    # Jacobian; `boundary_errors` checks them once): at a boundary with given angles every row,
    # at one with free angles the swing velocity where its given rates are zero (then it is zero
    # whatever the angles), and the joint speeds at both (the rates are always given).
    free, moving, rest = problem.free_q, problem.layout.moving, problem.layout.rest
    ends = ((0, 0), (1, n - 1))
    pose = np.array([k for b, k in ends if free[b]], int)
    vel = np.array([k for b, k in ends if free[b] and moving[b]], int)
    given = [k for b, k in ends if not free[b]]
    state = np.setdiff1d(every, given)  # rows of the state at a sample
    # At rest (qd = qdd = 0) the contact wrench is the weight whatever the angles: F = m g
    # vertical, no shear, no torsion, so the friction rows there are constants (m g mu below
    # their bound) that no decision variable changes.
    still = np.setdiff1d(state, [k for b, k in ends if free[b] and rest[b]])
    out = {g: pose for g in ("swing_position", "swing_orientation")}
    out.update(swing_velocity=vel, swing_angular_velocity=vel)
    out.update(joint_angle=state, joint_speed=every[1:-1], joint_torque=state, self_collision=state)
    out.update(floor=inner, friction=still, zmp=state)
    return out


def row_samples(problem: Problem, n: int | None = None) -> dict:
    """{group: (rows,) int}: the sample each row of `groups` depends on (via points by default)."""
    n = len(problem.via_t) if n is None else n
    smp = group_samples(problem, n)
    rows = _rows_per_sample(problem.robot, problem.layout)
    return {g: np.repeat(smp[g], r) for g, r in rows.items()}


@functools.cache
def _rows_per_sample(robot: Robot, layout: Layout) -> dict:
    """{group: rows per sample}, in `group_blocks` order: shapes, which depend on the robot and
    the layout only, so the dynamics is traced for them once per process (0.7 s a trace on the
    paper layout; a sweep asked for them a dozen times per run)."""
    problem = _unit_problem(robot, layout)
    z = jax.ShapeDtypeStruct((len(problem.via_t), 12), jnp.float64)
    blocks = jax.eval_shape(lambda q: group_blocks(problem, evaluate_states(problem, q, q, q)), z)
    return {g: b.shape[-1] for g, b in blocks.items()}


def _trapezoid(t):
    """Trapezoid weights (K,) of the sample times t (K,) (numpy or traced)."""
    if isinstance(t, np.ndarray):
        w = np.zeros_like(t)
        dt = np.diff(t)
        w[:-1] += dt / 2
        w[1:] += dt / 2
        return w
    dt = jnp.diff(t) / 2
    return jnp.zeros_like(t).at[:-1].add(dt).at[1:].add(dt)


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


COST_SCALE = 10.0  # J: the surrogate is O(1) for a typical gait, against O(1) scaled violations


def via_states(problem: Problem, x):
    """Joint states at the via points from the decision vector (..., n): q, qd, qdd (..., K, 12).

    Linear in x: column d of the state (q_j, qd_j, qdd_j for d = j, 12 + j, 24 + j) at via point
    k is sum_n via_basis[d // 12, n, k] ctrl[j, n] with ctrl = problem.ctrl(x).
    """
    return spline.evaluate(problem.ctrl(x), problem.via_basis)


def nlp_blocks(problem: Problem, q, qd, qdd):
    """The scaled NLP at via-point states (..., K, 12) each, before flattening.

    Returns:
      power (..., K, 12) W: qd_j tau_j at every via point (the cost is `surrogate_cost` of it),
      {group: (..., K_g, r) scaled constraint rows} (eq = 0, in <= 0; torque and friction
      tightened, see GROUPS).
    """
    tighten = {g: GROUPS[g][2] * FEAS_TOL for g in TIGHTEN}
    ev = evaluate_states(problem, q, qd, qdd)
    blocks = group_blocks(problem, ev, tighten)
    return ev.qd * ev.tau, {g: b / GROUPS[g][2] for g, b in blocks.items()}


def surrogate_cost(problem: Problem, power):
    """The optimiser's smooth cost of the via-point powers (..., K, 12): the trapezoid integral of
    (P + sqrt(P^2 + eps^2)) / 2 over the via points, divided by COST_SCALE."""
    sp_ = 0.5 * (power + jnp.sqrt(power * power + POWER_SMOOTHING**2))
    w = jnp.asarray(_trapezoid(problem.via_t) / COST_SCALE, power.dtype)
    # a sum, not a product with the constant w: under vmap that would round by lane position
    return jnp.sum(sp_ * w.reshape((1,) * (sp_.ndim - 2) + (-1, 1)), axis=(-2, -1))


EQ_GROUPS = tuple(g for g in GROUPS if GROUPS[g][0] == "eq")
IN_GROUPS = tuple(g for g in GROUPS if GROUPS[g][0] == "in")


def flatten_rows(blocks: dict):
    """(c_eq (..., m_eq), c_in (..., m_in)) from `nlp_blocks`' rows, in GROUPS order."""

    def flat(names):
        return jnp.concatenate([blocks[g].reshape(blocks[g].shape[:-2] + (-1,)) for g in names], -1)

    return flat(EQ_GROUPS), flat(IN_GROUPS)


def nlp(problem: Problem):
    """The scaled NLP for the solver: fun(x) -> (surrogate cost, c_eq, c_in), one start."""

    def fun(x, args=None):
        power, blocks = nlp_blocks(problem, *via_states(problem, x))
        return (surrogate_cost(problem, power), *flatten_rows(blocks))

    return fun


def nlp_rows(problem: Problem) -> dict:
    """{"eq" | "in": (m,) int}: the via point each row of the NLP's c_eq and c_in uses."""
    rs = row_samples(problem)
    return {
        k: np.concatenate([rs[g] for g in names])
        for k, names in (("eq", EQ_GROUPS), ("in", IN_GROUPS))
    }


def state_jacobian(problem: Problem, x):
    """The scaled NLP and its derivatives with respect to the via-point states, one start.

    Every row of the NLP (and every via-point power) depends on the state of one via point only,
    so one forward-mode tangent per state component, set at all via points at once, gives every
    row's derivative: 36 tangents instead of 12 (Np - 3). They are pushed in three groups (q, qd,
    qdd) so that the tangents of qd and qdd skip the position kinematics (symbolic zeros): about
    1.6x faster than one jacfwd over the 36.

    Returns:
      (power (K, 12), blocks {group: (K_g, r)}) as `nlp_blocks`, and their derivatives
      (d_power (36, K, 12), d_blocks {group: (36, K_g, r)}): entry d is the derivative with
      respect to state component d (q_j, qd_j, qdd_j for d = j, 12 + j, 24 + j) at the row's own
      via point.
    """
    q, qd, qdd = via_states(problem, x)
    args = (q, qd, qdd)
    eye = jnp.broadcast_to(jnp.eye(12, dtype=q.dtype)[:, None, :], (12,) + q.shape)
    tangents = []
    for i in range(3):

        def f(a, i=i):
            return nlp_blocks(problem, *(a if j == i else args[j] for j in range(3)))

        tangents.append(jax.vmap(lambda t, f=f, i=i: jax.jvp(f, (args[i],), (t,))[1])(eye))
    primal = nlp_blocks(problem, *args)
    deriv = jax.tree.map(lambda *t: jnp.concatenate(t, 0), *tangents)
    return primal, deriv


def _ctrl_transpose(problem: Problem, dtype):
    """x_bar = transpose of the linear map x -> problem.ctrl(x), applied to (12, Np) cotangents."""
    lin = jax.linear_transpose(problem.ctrl_linear, jax.ShapeDtypeStruct((problem.n_free,), dtype))
    return lambda c: lin(c)[0]


def to_x(problem: Problem, d_rows, samples):
    """Row gradients with respect to x (m, n) from state derivatives (36, m) of rows at via
    points `samples` (m,)."""
    b = jnp.asarray(problem.via_basis, d_rows.dtype)[:, :, samples]  # (3, Np, m)
    d = d_rows.reshape((3, 12) + d_rows.shape[1:])  # (3, 12, m)
    ctrl_rows = jnp.einsum("djm,dnm->mjn", d, b)  # (m, 12, Np)
    return jax.vmap(_ctrl_transpose(problem, d_rows.dtype))(ctrl_rows)


def nlp_jacobian(problem: Problem):
    """jac(x) -> (f, c_eq, c_in, grad_f (n,), J_eq (m_eq, n), J_in (m_in, n)), exact, one start.

    Dense, for outside solvers (IPOPT) and the certificate; the batched solver uses the state
    derivatives of `state_jacobian` directly.
    """
    rows = nlp_rows(problem)

    def jac(x, args=None):
        (power, blocks), (d_power, d_blocks) = state_jacobian(problem, x)
        f, fvjp = jax.vjp(lambda p: surrogate_cost(problem, p), power)
        w = fvjp(jnp.ones_like(f))[0]  # (K, 12) d f / d power
        d_f = jnp.einsum("dkj,kj->dk", d_power, w)  # (36, K)
        g = to_x(problem, d_f, np.arange(len(problem.via_t))).sum(0)
        c_eq, c_in = flatten_rows(blocks)
        d_eq, d_in = (
            jnp.concatenate([d_blocks[n].reshape(36, -1) for n in names], -1)
            for names in (EQ_GROUPS, IN_GROUPS)
        )
        return f, c_eq, c_in, g, to_x(problem, d_eq, rows["eq"]), to_x(problem, d_in, rows["in"])

    return jac


def nlp_hessian(problem: Problem):
    """hess(x, sigma, lam_eq, lam_in) -> (n, n): the exact Hessian of the NLP's Lagrangian
    sigma f + lam_eq.c_eq + lam_in.c_in, one start (for IPOPT's exact-Hessian mode).

    Every row and every via-point power depends on its own via point's state only, and the
    surrogate cost is a sum over via points, so the Lagrangian is a sum of functions of one
    via point's state each: its state-space Hessian is block diagonal, 36 x 36 per via point.
    One forward-over-reverse tangent per state component, set at all via points at once, gives
    every block (36 Hessian-vector products instead of n = 12 (Np - 3)); the state is linear in
    x, so the x Hessian is sum_k S_k^T H_k S_k with S_k the state map of via point k.
    """
    n = problem.n_free

    def lagrangian(s, sigma, lam_eq, lam_in):
        power, blocks = nlp_blocks(problem, s[..., :12], s[..., 12:24], s[..., 24:])
        c_eq, c_in = flatten_rows(blocks)
        return sigma * surrogate_cost(problem, power) + lam_eq @ c_eq + lam_in @ c_in

    def state(x):
        return jnp.concatenate(via_states(problem, x), -1)  # (K, 36)

    def hess(x, sigma, lam_eq, lam_in):
        s_of_x = jax.jacfwd(state)(jnp.zeros(n, x.dtype))  # (K, 36, n), constant: linear map
        s = state(x)
        grad = jax.grad(lagrangian)
        eye = jnp.broadcast_to(jnp.eye(36, dtype=x.dtype)[:, None, :], (36,) + s.shape)
        cols = jax.vmap(lambda t: jax.jvp(lambda s: grad(s, sigma, lam_eq, lam_in), (s,), (t,))[1])(
            eye
        )  # (36 d, K, 36 e): H_k[e, d]
        return jnp.einsum("kdn,dke,kem->nm", s_of_x, cols, s_of_x)

    return hess


class NLPLin(NamedTuple):
    """The linearisation of the scaled NLP at one point (`nlp_model`), in state space.

    f (), power (K, 12) W, c_eq (m_eq,), c_in (m_in,): values. jac (K, R, 36): the derivative of
    every row (and of every via-point power, the last 12 of the R) with respect to its own via
    point's state, padded to R rows at every via point (zeros where a group is not enforced).
    """

    f: jax.Array
    power: jax.Array
    c_eq: jax.Array
    c_in: jax.Array
    jac: jax.Array


def _model_layout(problem: Problem):
    """Static index maps of `nlp_model` (numpy): the padded (K, R) row layout, the map from x
    to the via-point states, and the local B-spline structure of that map, for a step of
    t_f = Np - 3 s (unit time scale: `spline.unit_basis`); `nlp_model` scales them by the
    gait's own. They depend on the robot and the layout only, not on the gait's numbers."""
    return _layout_of(problem.robot, problem.layout)


@functools.cache
def _layout_of(robot: Robot, layout: Layout):
    with jax.ensure_compile_time_eval():  # numbers, even when first asked for inside a jit
        return _layout(_unit_problem(robot, layout))


def _unit_problem(robot: Robot, layout: Layout) -> Problem:
    """A stand-in with the layout's shapes, t_f = Np - 3 s (unit time scale) and neutral
    numbers: what the static layout is computed from."""
    npc = layout.n_ctrl
    via_s, dense_s = np.linspace(0, 1, layout.n_via), np.linspace(0, 1, layout.n_dense)
    boundary = None
    if not layout.periodic:
        boundary = np.zeros((2, 3, 12))
        for b, free in enumerate(layout.free_q):
            boundary[b, 0] = np.nan if free else 0.0
            boundary[b, 1] = float(layout.moving[b])
            boundary[b, 2] = float(not layout.rest[b])
    one, z3 = np.float64(1.0), np.zeros(3)
    gait = Gait(
        step_time=np.float64(npc - 3),
        width=one,
        start=z3,
        end=z3,
        angle_limit=robot.angle_limit,
        speed_limit=robot.speed_limit,
        torque_limit=robot.torque_limit,
        via_t=via_s * (npc - 3),
        via_basis=spline.unit_basis(npc, via_s),
        dense_t=dense_s * (npc - 3),
        dense_basis=spline.unit_basis(npc, dense_s),
        bounds=Bounds(*([one] * len(Bounds._fields))),
        boundary=boundary,
    )
    return Problem(robot, layout, gait)


def _layout(problem: Problem):
    n_via, npc, nf = len(problem.via_t), problem.n_ctrl, problem.n_free
    samples = group_samples(problem, n_via)
    z = jax.ShapeDtypeStruct((n_via, 12), jnp.float64)
    shapes = jax.eval_shape(lambda q: nlp_blocks(problem, q, q, q)[1], z)
    width = {g: shapes[g].shape[-1] for g in GROUPS}
    offset, r = {}, 0
    for g in GROUPS:
        offset[g], r = r, r + width[g]
    n_rows = r + 12  # every group's rows, then the 12 powers
    # flat row i of c_eq / c_in <-> position k * n_rows + column in the padded layout
    pos = {
        g: (samples[g][:, None] * n_rows + offset[g] + np.arange(width[g])[None]).reshape(-1)
        for g in GROUPS
    }
    eq_pos = np.concatenate([pos[g] for g in EQ_GROUPS])
    in_pos = np.concatenate([pos[g] for g in IN_GROUPS])
    # padded position -> flat index into concat(w_eq, w_in, [0]) (the last entry: a zero)
    gather = np.full(n_via * n_rows, len(eq_pos) + len(in_pos))
    gather[eq_pos] = np.arange(len(eq_pos))
    gather[in_pos] = len(eq_pos) + np.arange(len(in_pos))
    # local structure: via point k touches control points seg_k .. seg_k + 3 of every joint
    seg, _ = spline.unit_segment(npc, np.linspace(0.0, 1.0, n_via))
    local = np.stack([problem.via_basis[:, seg + i, np.arange(n_via)] for i in range(4)], -1)
    n_seg = npc - 3
    # the via points of each segment: a contiguous range, seg is sorted
    spans = [(int(np.searchsorted(seg, i)), int(np.searchsorted(seg, i, "right"))) for i in
             range(n_seg)]  # fmt: skip
    # full control points (12 * Np) -> free parameters: ctrl = T x with T a signed selection
    t = np.stack([np.asarray(problem.ctrl_linear(e)).reshape(-1) for e in np.eye(nf)], -1)
    selection = _signed_selection(t)
    gram = _gram_structure(offset, width, samples, n_via, n_rows)
    return {
        "n_rows": n_rows,
        "eq_pos": eq_pos,
        "in_pos": in_pos,
        "gather": gather,
        "samples": samples,
        "offset": offset,
        "local": local.transpose(1, 0, 2),  # (K, 3, 4)
        "spans": spans,
        "seg": seg,
        "gram": gram,
        **selection,
    }


# The structure of `group_blocks`' rows that the Gram matrix of `nlp_model` skips the zeros of:
# a box group's rows are [s - hi, lo - s] of one state block s (q: components 0-11, qd: 12-23),
# so each row has one non-zero derivative; a paired group's rows are [v - hi, lo - v], the second
# half the exact negation of the first (the same J^T J, weighted by the sum of the two weights).
BOX_GROUPS = {"joint_angle": 0, "joint_speed": 12}
PAIRED_GROUPS = ("joint_torque",)


def _gram_structure(offset, width, samples, n_via, n_rows) -> dict:
    """Index maps of the structured Gram matrix (`nlp_model.gram`), padded (K, R) columns:

    main (M,), partner (M,): the rows formed at every via point, and the column whose weight adds
        to each (a paired row's negated copy; n_rows, a zero weight, where there is none);
    box [(cols (12,), comps (12,))]: rows with one non-zero derivative, at state component comps;
    sparse [(samples (S,), cols (C,))]: groups enforced at a few via points only (the swing pose
        and velocity: one of 48 in a periodic step), formed there alone.
    The 12 powers (the last 12 columns) are main rows. Tested against the dense J^T D J."""
    main, partner, box, sparse = [], [], [], {}
    for g in GROUPS:
        cols, smp = offset[g] + np.arange(width[g]), samples[g]
        if len(smp) == 0:  # enforced nowhere: zero weights
            continue
        if g in BOX_GROUPS:
            half = width[g] // 2
            comps = BOX_GROUPS[g] + np.arange(half)
            box += [(cols[:half], comps), (cols[half:], comps)]
        elif g in PAIRED_GROUPS:
            half = width[g] // 2
            main += list(cols[:half])
            partner += list(cols[half:])
        elif 4 * len(smp) < n_via:
            key = tuple(int(k) for k in smp)
            sparse[key] = sparse.get(key, []) + list(cols)
        else:
            main += list(cols)
            partner += [n_rows] * len(cols)
    power = n_rows - 12 + np.arange(12)
    main, partner = np.r_[main, power].astype(int), np.r_[partner, [n_rows] * 12].astype(int)
    return {
        "main": main,
        "partner": partner,
        "box": box,
        "sparse": [(np.array(k), np.array(c)) for k, c in sparse.items()],
    }


def _signed_selection(t: np.ndarray) -> dict:
    """T (12 Np, n), the map x -> control points, as index arrays: every row of T is zero or
    +-1 at one column (a control point is a free parameter, its mirror copy or a fixed value),
    so T x and T^T u are gathers and sums of a fixed number of terms. (As matrix products with
    the constant T, the lanes of a vmap would be one product whose rounding depends on a lane's
    position in it.)

    Returns ctrl_src, ctrl_sign (12 Np,): (T x)_r = ctrl_sign_r x[ctrl_src_r]; free_rows,
    free_sign (n, C): (T^T u)_j = sum_c free_sign_jc u[free_rows_jc], C the most rows of one
    column (unused slots have sign 0)."""
    nonzero = t != 0
    if not (np.isin(t, (-1.0, 0.0, 1.0)).all() and (nonzero.sum(1) <= 1).all()):
        raise ValueError("the control-point map is not a signed selection")
    ctrl_src = np.argmax(nonzero, 1)
    ctrl_sign = t[np.arange(len(t)), ctrl_src]
    n_copies = max(int(nonzero.sum(0).max()), 1)
    free_rows = np.zeros((t.shape[1], n_copies), int)
    free_sign = np.zeros((t.shape[1], n_copies))
    for j in range(t.shape[1]):
        rows = np.flatnonzero(nonzero[:, j])
        free_rows[j, : len(rows)], free_sign[j, : len(rows)] = rows, t[rows, j]
    return {"ctrl_src": ctrl_src, "ctrl_sign": ctrl_sign, "free_rows": free_rows,
            "free_sign": free_sign}  # fmt: skip


def nlp_model(problem: Problem):
    """The walking NLP as a `solver.Model`: exact first derivatives from `state_jacobian`, the
    cost as the smoothed positive part (phi) of the via-point powers, and every product formed
    in the 36-dimensional state space of each via point: the rows of one via point touch only 4
    of the Np control points of every joint, so the 108 x 108 Gram matrix is assembled from
    48 x 48 local blocks, each from the rows that are not known zeros (`_gram_structure`)."""
    from jaxwalk.solver import Model

    lay = _model_layout(problem)
    n_via, n_rows, npc = len(problem.via_t), lay["n_rows"], problem.n_ctrl
    weights = _trapezoid(problem.via_t) / COST_SCALE
    # the gait's time scale (1, h, h^2) on the unit layout's q, qd, qdd weights (local_basis)
    scale = spline.time_scale(npc, problem.gait.step_time)

    seg, n_seg = lay["seg"], npc - 3
    window = seg[:, None] + np.arange(4)[None, :]  # (K, 4) control points of each via point
    structure = lay["gram"]  # which rows the Gram matrix forms, and how (`_gram_structure`)

    # Every product with a constant of the layout is written as gathers and elementwise sums
    # of a fixed number of terms, never as a matrix product: under vmap the lanes of a product
    # with a constant are one matrix multiplication, whose blocking (and so a lane's rounding)
    # depends on the number of lanes (measured on the paper layout: 2e-5 in the first step
    # between pools of 4 and 8 lanes, then other minima).
    def local_basis(dtype):  # (K, 3, 4): the via points' B-spline weights, in the gait's time
        return jnp.asarray(lay["local"], dtype) * jnp.asarray(scale, dtype)[None, :, None]

    def ctrl_of(s):  # T s as (12, Np)
        return (jnp.asarray(lay["ctrl_sign"], s.dtype) * s[lay["ctrl_src"]]).reshape(12, npc)

    def free_of(u):  # T^T u, u (12 Np, ...) -> (n, ...)
        sign = jnp.asarray(lay["free_sign"], u.dtype)
        extra = (None,) * (u.ndim - 1)
        terms = [sign[(slice(None), c, *extra)] * u[lay["free_rows"][:, c]] for c in
                 range(sign.shape[1])]  # fmt: skip
        return sum(terms[1:], terms[0])

    def to_ctrl(c):  # (K, ..., 4) per via point and window slot -> (..., Np), summed by segment
        per_seg = jnp.stack([c[a:b].sum(0) for a, b in lay["spans"]])  # (n_seg, ..., 4)
        widths = [(0, 0)] * (per_seg.ndim - 2)
        return sum(jnp.pad(per_seg[i], (*widths, (i, npc - 4 - i))) for i in range(n_seg))

    def pad(w_cost, w_eq, w_in):  # flat weights -> (K, R)
        flat = jnp.concatenate([w_eq, w_in, jnp.zeros((1,), w_eq.dtype)])
        return jnp.concatenate([flat[lay["gather"]].reshape(n_via, n_rows)[:, :-12], w_cost], 1)

    def linearize(x):
        (power, blocks), (d_power, d_blocks) = state_jacobian(problem, x)
        c_eq, c_in = flatten_rows(blocks)
        parts = []
        for g in GROUPS:
            smp, blk = lay["samples"][g], d_blocks[g]
            if isinstance(_slice(smp), slice):  # a contiguous range of via points
                parts.append(
                    jnp.pad(blk, ((0, 0), (int(smp[0]), n_via - int(smp[-1]) - 1), (0, 0)))
                )
            else:  # the two ends of a fixed step, or none
                z = jnp.zeros((blk.shape[0], n_via, blk.shape[2]), blk.dtype)
                parts.append(z.at[:, smp].set(blk))
        jac = jnp.concatenate(parts + [d_power], -1).transpose(1, 2, 0)  # (K, R, 36)
        return NLPLin(surrogate_cost(problem, power), power, c_eq, c_in, jac)

    def phi(power):
        w = jnp.asarray(weights, power.dtype)[:, None]
        root = jnp.sqrt(power * power + POWER_SMOOTHING**2)
        d1 = w * 0.5 * (1.0 + power / root)
        d2 = w * 0.5 * POWER_SMOOTHING**2 / root**3
        return surrogate_cost(problem, power), d1, d2

    def jvp(lin, s):
        win = ctrl_of(s)[:, window].transpose(1, 0, 2)  # (K, 12, 4)
        bl = local_basis(s.dtype)
        ds = sum(bl[:, :, None, i] * win[:, None, :, i] for i in range(4))  # (K, 3, 12)
        ds = ds.reshape(n_via, 36)
        rows = jnp.einsum("krd,kd->kr", lin.jac, ds)
        flat = rows.reshape(-1)
        return rows[:, -12:], flat[lay["eq_pos"]], flat[lay["in_pos"]]

    def vjp(lin, w_cost, w_eq, w_in):
        gs = jnp.einsum("krd,kr->kd", lin.jac, pad(w_cost, w_eq, w_in)).reshape(n_via, 3, 12)
        bl = local_basis(gs.dtype)
        c = sum(bl[:, d, None, :] * gs[:, d, :, None] for d in range(3))  # (K, 12, 4)
        return free_of(to_ctrl(c).reshape(-1))

    def gram(lin, d_cost, d_eq, d_in):
        return assemble(state_gram(lin.jac, pad(d_cost, d_eq, d_in)))

    def state_gram(jac, d):  # J^T diag(d) J per via point (K, 36, 36), the known zeros skipped
        d = jnp.concatenate([d, jnp.zeros((n_via, 1), d.dtype)], 1)  # column R: a zero weight
        main = jac[:, structure["main"], :]
        w = d[:, structure["main"]] + d[:, structure["partner"]]
        hs = jnp.einsum("kra,kr,krb->kab", main, w, main)
        diag = jnp.zeros((n_via, 36), d.dtype)
        for cols, comps in structure["box"]:
            diag = diag.at[:, comps].add(d[:, cols] * jac[:, cols, comps] ** 2)
        hs = hs.at[:, np.arange(36), np.arange(36)].add(diag)
        for smp, cols in structure["sparse"]:
            part = jac[smp][:, cols, :]
            hs = hs.at[smp].add(jnp.einsum("kra,kr,krb->kab", part, d[smp][:, cols], part))
        return hs

    def assemble(hs):  # T^T (sum over via points of L_k^T hs_k L_k) T, (n, n)
        bl = local_basis(hs.dtype)
        # the local 48 x 48 block of every via point, L^T hs L with L = kron(bl_k, I_12); as
        # broadcast products (contractions over 3 are too small for matrix multiplication)
        h5 = hs.reshape(n_via, 3, 12, 3, 12)
        a = sum(h5[:, :, :, e, :, None] * bl[:, None, None, e, None, :] for e in range(3))
        loc = sum(bl[:, d, None, :, None, None] * a[:, d, :, None, :, :] for d in range(3))
        # per segment, the sum of its via points' blocks, as sums of slices: a product with a
        # 0/1 matrix would be one matrix multiplication over all lanes, whose rounding differs
        # with a lane's position in it (measured: 6e-11 in the Gram matrix, then other iterates)
        per_seg = jnp.stack([loc[a:b].sum(0) for a, b in lay["spans"]])
        # segment i spans control points i .. i + 3: added in place, the same sums in the same
        # order as padding every block to the full matrix and adding those (0.17 ms per lane up
        # to here on the paper layout, against 0.39 ms so)
        full = jnp.zeros((12, npc, 12, npc), hs.dtype)
        for i in range(n_seg):
            full = full.at[:, i : i + 4, :, i : i + 4].add(per_seg[i])
        rows = free_of(full.reshape(12 * npc, 12 * npc))  # T^T full, (n, 12 Np)
        return free_of(rows.T).T  # T^T full T

    return Model(linearize, phi, jvp, vjp, gram)


def violations(problem: Problem, ctrl, basis=None) -> dict:
    """Largest violation of every group in its own unit (>= 0), at the via points by default."""
    ev = evaluate(problem, ctrl, problem.via_basis if basis is None else basis)
    g = groups(problem, ev)
    return {  # 0 for a group a fixed step does not enforce (no rows)
        n: (
            jnp.max(jnp.abs(v), -1, initial=0.0)
            if GROUPS[n][0] == "eq"
            else jnp.maximum(jnp.max(v, -1), 0.0)
            if v.shape[-1]
            else jnp.zeros(v.shape[:-1], v.dtype)
        )
        for n, v in g.items()
    }


def margins(problem: Problem, ctrl) -> dict:
    """Smallest margin (distance to the bound, own unit; < 0 is a violation) of every group
    with rows (a fixed step leaves some swing groups out)."""
    ev = evaluate(problem, ctrl, problem.via_basis)
    return {
        n: (-jnp.max(jnp.abs(v), -1) if GROUPS[n][0] == "eq" else -jnp.max(v, -1))
        for n, v in groups(problem, ev).items()
        if v.shape[-1]
    }
