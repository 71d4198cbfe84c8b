"""Initial guesses of the global search (section IV-C): random pelvis pose + inverse kinematics.

`line`: the paper's first approach. Both soles on their footprints at t = 0 (eq. 6) by IK from a
uniformly random pelvis pose; the end configuration is the mirror of the start (periodic gait);
the interior control points lie on the straight line between them, at rest at both ends.

`arc`: replaces the paper's RRT. The same random start, then IK along a lifted swing-foot arc
(flat foot, clear of the virtual floor) while the pelvis moves from its start to its end pose;
the spline is fitted to those configurations by linear least squares on the free parameters, so
the guess already clears the floor and keeps the feet apart from the start.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import kinematics as kin
from jaxwalk import spatial as sp
from jaxwalk import spline
from jaxwalk.problem import STANCE, SWING, Problem

IK_ITERS = 40
ARC_SAMPLES = 24


def _rpy_matrix(rpy):
    """Rotation (tuple form) of roll-pitch-yaw angles (..., 3): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    rx = sp.axis_rotation((1, 0, 0), jnp.cos(r), jnp.sin(r))
    ry = sp.axis_rotation((0, 1, 0), jnp.cos(p), jnp.sin(p))
    rz = sp.axis_rotation((0, 0, 1), jnp.cos(y), jnp.sin(y))
    return sp.matmul(rz, sp.matmul(ry, rx))


def _rot_error(rot, target):
    """Small-angle rotation vector of target^T rot (zero when equal)."""
    e = sp.matmul(sp.transpose(target), rot)
    return (0.5 * (e[2][1] - e[1][2]), 0.5 * (e[0][2] - e[2][0]), 0.5 * (e[1][0] - e[0][1]))


def _pose_residual(problem: Problem, q, pelvis_pos, pelvis_rot, swing_pos):
    """12 residuals: pelvis pose (3 + 3) and flat swing sole at swing_pos (3 + 3)."""
    robot = problem.robot
    z = [jnp.zeros_like(q[..., 0])] * 12
    bodies, _ = kin.walk_tree(robot, STANCE, kin.unstack(q), z, z)
    pel = bodies[robot.root_body]
    sole = robot.sole[SWING]
    foot = bodies[sole.body]
    pos = kin.point_state(foot, sole.offset)[0]
    rot = sp.matmul(foot.rot, sp.mconst(sole.rot))
    res = (
        sp.vsub(pel.pos, pelvis_pos)
        + _rot_error(pel.rot, pelvis_rot)
        + sp.vsub(pos, swing_pos)
        + _rot_error(rot, sp.IDENTITY)
    )
    return jnp.stack([jnp.broadcast_to(r, q.shape[:-1]) for r in res], -1)


def solve_ik(problem: Problem, q0, pelvis_pos, pelvis_rot, swing_pos, iters=IK_ITERS):
    """Damped Gauss-Newton IK for one configuration (vmap it); angles kept inside the limits.

    Returns: (q (12,), residual norm ()).
    """
    lo, hi = jnp.asarray(problem.angle_limit, q0.dtype).T

    def res(q):
        return _pose_residual(problem, q, pelvis_pos, pelvis_rot, swing_pos)

    def step(q, _):
        r = res(q)
        j = jax.jacfwd(res)(q)
        dq = jnp.linalg.solve(j.T @ j + 1e-6 * jnp.eye(12, dtype=q.dtype), j.T @ r)
        q = q - jnp.clip(dq, -0.3, 0.3)
        return jnp.clip(q, lo, hi), None

    q, _ = jax.lax.scan(step, q0, None, length=iters)
    return q, jnp.linalg.norm(res(q))


POSE_TRIES = 4  # random pelvis poses tried per start until one solves the IK


class GuessInputs(NamedTuple):
    """The numbers of a case that the guesses need beyond its Problem, computed on the host
    (`guess_inputs`) and passed traced, so that the compiled guesses serve every gait."""

    seed_q: jax.Array  # (12,) the IK's bent-knee seed (`_initial_q`)
    box: jax.Array  # (2, 2, 6) random pelvis pose box (lo, hi) at t = 0 and at t_f


def guess_inputs(problem: Problem) -> GuessInputs:
    """`GuessInputs` of a problem with concrete numbers (not inside a trace of its gait; it
    may be inside a trace of something else: they are numbers even there)."""
    with jax.ensure_compile_time_eval():
        box = np.zeros((2, 2, 6))
        if problem.periodic:
            box[0] = box[1] = _pelvis_box(problem, float(problem.start[0]))
        else:
            for b in (0, 1):
                if problem.free_q[b]:
                    target = problem.start if b == 0 else problem.end
                    rest = problem.layout.rest[b]
                    box[b] = _pelvis_box(problem, float(target[0]), at_rest=rest)
        return GuessInputs(np.asarray(_initial_q(problem, jnp.float64)), box)


def start_indices(starts) -> jax.Array:
    """The start indices (n,) that `starts` names: a count n (starts 0 ... n-1) or the indices.
    Every random number of start i is drawn from fold_in(key, i), so start i is the same in
    every search with the same seed, whichever starts are drawn beside it."""
    if isinstance(starts, (int, np.integer)):
        return jnp.arange(int(starts))
    return jnp.asarray(starts)


def random_pelvis(problem: Problem, key, starts, tries=POSE_TRIES, inputs=None):
    """Random pelvis poses at t = 0 in a box between the feet: position (n, tries, 3), rpy
    (n, tries, 3) for the n starts `starts` (`start_indices`). Start i's poses are drawn from
    fold_in(key, i) alone."""
    inputs = guess_inputs(problem) if inputs is None else inputs
    lo, hi = jnp.asarray(inputs.box[0, 0]), jnp.asarray(inputs.box[0, 1])
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(start_indices(starts))
    u = jax.vmap(lambda k: jax.random.uniform(k, (tries, 6)))(keys)
    box = lo[None, None] + u * (hi - lo)[None, None]
    return box[..., :3], box[..., 3:]


def _pelvis_box(problem: Problem, swing_x: float, at_rest: bool = False):
    """(lo, hi) of the random pelvis pose (position, rpy) with the swing sole at x = swing_x.

    Between the feet, the height keeping both soles within 87..98% of the legs' reach from their
    hips. A pose at rest in single support has its COM over the stance sole (its ZMP is the
    COM's projection), so there the box sits over the stance foot instead.
    """
    width = float(problem.gait.width)
    reach = leg_reach(problem.robot)
    hip_y = hip_half_width(problem.robot)
    horiz = np.hypot(abs(swing_x) / 2, max(width / 2 - hip_y, 0.0))
    z_top = np.sqrt(max(reach**2 - horiz**2, 0.0)) - _hip_height(problem.robot)
    if at_rest:
        x_lo, x_hi, y_lo, y_hi = -0.02, 0.02, -0.03, 0.03
    else:
        x_lo, x_hi = sorted((0.75 * swing_x, 0.25 * swing_x))
        if x_hi - x_lo < 0.04:  # feet nearly side by side
            x_lo, x_hi = (x_lo + x_hi) / 2 - 0.02, (x_lo + x_hi) / 2 + 0.02
        y_lo, y_hi = -width / 2 - 0.02, -width / 2 + 0.02
    z_lo = _lowest_height(problem, swing_x, (x_lo + x_hi) / 2, (y_lo + y_hi) / 2, z_top)
    lo = np.array([x_lo, y_lo, z_lo, -0.08, -0.08, -0.08])
    hi = np.array([x_hi, y_hi, z_top - 0.02, 0.08, 0.08, 0.08])
    return lo, hi


def _lowest_height(problem: Problem, swing_x: float, x: float, y: float, z_top: float) -> float:
    """The bottom of the random pelvis heights: z_top - 0.12 m, or the lowest height on a 5 mm
    grid up to z_top - 0.02 m at which the IK puts both soles flat on their footprints with
    the pelvis level over (x, y), where that is higher. A robot whose joint ranges stop it
    crouching that deep (Berkeley Humanoid's ankles: 0.52 rad of dorsiflexion) then draws its
    heights where its legs reach, not mostly where no start can stand (biped12 reaches the
    whole range: its box is unchanged)."""
    zs = np.arange(z_top - 0.12, z_top - 0.02 + 1e-9, 0.005)
    swing = np.array([swing_x, -float(problem.gait.width), 0.0])
    xyz = np.stack([np.full_like(zs, x), np.full_like(zs, y), zs], -1)
    seed = np.asarray(_initial_q(problem, jnp.float64))
    with jax.ensure_compile_time_eval():  # constants of the robot and the gait, also in a jit
        ok = np.asarray(_level_ik_errors(problem, seed, xyz, swing)) < 1e-4
    return float(zs[np.argmax(ok)]) if ok.any() else float(zs[0])


@jax.jit
def _level_ik_errors(problem: Problem, seed, xyz, swing):
    """IK residuals (K,) with the pelvis level at the positions xyz (K, 3) and the swing sole
    flat at `swing` (3,), from the IK seed `seed` (12,)."""
    problem = problem.astype(xyz.dtype)
    level = _rpy_matrix(jnp.zeros(3, xyz.dtype))

    def err(p):
        return solve_ik(problem, seed, tuple(p), level, tuple(swing))[1]

    return jax.vmap(err)(xyz)


@functools.cache
def _leg_geometry(robot):
    """Hip centre (pelvis frame) of the right leg and its reach to the sole point at q = 0."""
    import mujoco

    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.locked_qpos
    d.qpos[robot.leg_qpos] = 0.0
    d.qpos[:3], d.qpos[3:7] = 0.0, [1, 0, 0, 0]
    mujoco.mj_kinematics(m, d)
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, robot.leg_joints[6])
    hip = d.xanchor[j].copy()
    pt = robot.sole["right"]
    sole = d.xpos[pt.body] + d.xmat[pt.body].reshape(3, 3) @ pt.offset
    return hip, float(np.linalg.norm(sole - hip))


def leg_reach(robot) -> float:
    """Distance from a hip centre to its sole point with the leg straight (q = 0), m."""
    return _leg_geometry(robot)[1]


def hip_half_width(robot) -> float:
    """Half the distance between the hip centres, m."""
    return abs(float(_leg_geometry(robot)[0][1]))


def _hip_height(robot) -> float:
    return float(_leg_geometry(robot)[0][2])


def _initial_q(problem: Problem, dtype):
    """A bent-knee seed for the IK: the knees bent by 0.6 rad, every other joint at 0 (inside
    its range). A knee is a joint named so, or one whose range starts at 0 (it bends one way
    only: a robot that names its knee `KFE`); a straight knee is a singular seed. On the host
    (`guess_inputs`): the problem's numbers must be concrete."""
    lo, hi = np.asarray(problem.angle_limit).T
    q = np.clip(np.zeros(12), lo + 1e-3, hi - 1e-3)
    for k, n in enumerate(problem.robot.leg_joints):
        if "knee" in n.lower() or abs(lo[k]) < 1e-9 < hi[k]:
            q[k] = np.clip(0.6, lo[k], hi[k])
    return jnp.asarray(q, dtype)


def start_configurations(problem: Problem, key, starts, dtype=jnp.float32, inputs=None):
    """The configurations of the n starts `starts` (`start_indices`) with both soles on their
    footprints (eq. 6).

    Each start tries POSE_TRIES random pelvis poses of its own (`random_pelvis`) and keeps the
    first whose IK converged inside the joint limits (the closest one if none did).

    Returns: q0 (n, 12), pelvis position (n, 3), pelvis rpy (n, 3), n_ik_ok () the number of
    starts whose IK converged.
    """
    inputs = guess_inputs(problem) if inputs is None else inputs
    starts = start_indices(starts)
    n = starts.shape[0]
    pos, rpy = random_pelvis(problem, key, starts, inputs=inputs)
    pos, rpy = pos.astype(dtype), rpy.astype(dtype)
    seed = jnp.asarray(inputs.seed_q, dtype)
    swing = jnp.asarray(problem.start, dtype)

    def one(p, a):
        return solve_ik(problem, seed, tuple(p), _rpy_matrix(a), tuple(swing))

    q, err = jax.vmap(jax.vmap(one))(pos, rpy)  # (n, tries, 12), (n, tries)
    pick, ok = _first_solved(err)
    rows = jnp.arange(n)
    return q[rows, pick], pos[rows, pick], rpy[rows, pick], jnp.sum(ok)


def _first_solved(err):
    """Per start, the first of its tries whose IK converged (the closest where none did), and
    whether one did: (pick (n,), ok (n,)) from the residuals err (n, tries)."""
    ok = err < 1e-4
    return jnp.where(ok.any(1), jnp.argmax(ok, 1), jnp.argmin(err, 1)), ok.any(1)


def line_guess(problem: Problem, q0):
    """Full control points (S, 12, Np): rest at q0, straight line to mirror(q0), rest there."""
    qf = (
        q0[..., problem.robot.mirror_index] * jnp.asarray(problem.robot.mirror_sign, q0.dtype)[None]
    )
    n = problem.n_ctrl
    s = np.clip((np.arange(n) - 2) / (n - 5), 0.0, 1.0)  # 0 for B_0..B_2, 1 for the last three
    s = jnp.asarray(s, q0.dtype)
    return q0[..., :, None] * (1 - s)[None, None] + qf[..., :, None] * s[None, None]


def _fit_matrix(problem: Problem, s) -> np.ndarray:
    """Least-squares map from joint angles (K * 12,) sampled at the normalised times s (K,) to
    the free parameters (the same for every gait of a layout)."""
    b = spline.unit_basis(problem.n_ctrl, s)[0]  # (Np, K)
    n_free = problem.n_free
    cols = []
    for i in range(n_free):
        x = np.zeros(n_free)
        x[i] = 1.0
        free = x.reshape(12, -1)
        rob = problem.robot
        ctrl = np.concatenate([free[rob.mirror_index, -3:] * rob.mirror_sign[:, None], free], 1)
        cols.append((ctrl @ b).T.ravel())  # (K * 12,)
    a = np.stack(cols, 1)
    return np.linalg.pinv(a)


ARC_S = np.linspace(0.0, 1.0, ARC_SAMPLES)  # t / t_f of the arc's samples
ARC_BLEND = 3 * ARC_S**2 - 2 * ARC_S**3  # smoothstep from the start to the end
ARC_BUMP = np.sin(np.pi * ARC_S) ** 2 * (ARC_S > 0) * (ARC_S < 1)  # the lift, 0 at both ends


def _swing_arc(problem: Problem, dtype, height=None):
    """The lifted swing-sole path (ARC_SAMPLES, 3): from its start to its end footprint at
    y = -width, `height` (default: the floor clearance + 4 cm) above the floor at mid-step."""
    g = problem.astype(dtype).gait
    h = height if height is not None else g.bounds.floor_clearance + 0.04
    return jnp.stack(
        [
            g.start[0] + (g.end[0] - g.start[0]) * jnp.asarray(ARC_BLEND, dtype),
            jnp.broadcast_to(-g.width, ARC_S.shape),
            h * jnp.asarray(ARC_BUMP, dtype),
        ],
        -1,
    )


def arc_guess(problem: Problem, q0, pelvis_pos, pelvis_rpy, height=None):
    """Full control points (S, 12, Np) from IK along a lifted swing-foot arc."""
    robot = problem.robot
    dtype = q0.dtype
    swing = _swing_arc(problem, dtype, height)
    qf = q0[:, robot.mirror_index] * jnp.asarray(robot.mirror_sign, dtype)[None]
    end_pos, end_rpy = _pelvis_pose(problem, qf)
    blend_j = jnp.asarray(ARC_BLEND, dtype)[:, None, None]
    pel_pos = pelvis_pos[None] * (1 - blend_j) + end_pos[None] * blend_j  # (K, S, 3)
    pel_rpy = pelvis_rpy[None] * (1 - blend_j) + end_rpy[None] * blend_j

    def one(qprev, inputs):
        p, a, sw = inputs
        q, _ = solve_ik(problem, qprev, tuple(p), _rpy_matrix(a), tuple(sw), iters=12)
        return q, q

    def per_start(q0_s, pos_s, rpy_s):
        _, qs = jax.lax.scan(one, q0_s, (pos_s, rpy_s, swing))
        return qs  # (K, 12)

    qs = jax.vmap(per_start, in_axes=(0, 1, 1))(q0, pel_pos, pel_rpy)  # (S, K, 12)
    qs = qs.at[:, 0].set(q0).at[:, -1].set(qf)
    fit = jnp.asarray(_fit_matrix(problem, ARC_S), dtype)
    x = qs.reshape(qs.shape[0], -1) @ fit.T
    return problem.ctrl(x)


def _rpy_of(rot):
    """Roll-pitch-yaw (..., 3) of a rotation in tuple form (inverse of _rpy_matrix)."""
    pitch = jnp.arcsin(jnp.clip(-rot[2][0], -1.0, 1.0))
    roll = jnp.arctan2(rot[2][1], rot[2][2])
    yaw = jnp.arctan2(rot[1][0], rot[0][0])
    return jnp.stack([roll, pitch, yaw], -1)


def _boundary_configurations(problem: Problem, key, starts, b: int, dtype, inputs: GuessInputs):
    """Start i's configuration at boundary b (0: t = 0, 1: t_f) of a fixed step: the given
    angles, or IK from random pelvis poses of its own (drawn from fold_in(fold_in(key, i), b)),
    the first that solved. Returns q (n, 12) and whether the IK solved (n,)."""
    bnd = jnp.asarray(problem.boundary[b], dtype)
    n = starts.shape[0]
    if not problem.free_q[b]:
        return jnp.broadcast_to(bnd[0], (n, 12)), jnp.ones((n,), bool)
    target = problem.start if b == 0 else problem.end
    lo, hi = (jnp.asarray(a, dtype) for a in inputs.box[b])
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, i), b))(starts)
    u = jax.vmap(lambda k: jax.random.uniform(k, (POSE_TRIES, 6), dtype))(keys)
    box = lo[None, None] + u * (hi - lo)[None, None]
    seed = jnp.asarray(inputs.seed_q, dtype)
    swing = tuple(jnp.asarray(target, dtype))

    def one(pose):
        return solve_ik(problem, seed, tuple(pose[:3]), _rpy_matrix(pose[3:]), swing)

    q, err = jax.vmap(jax.vmap(one))(box)  # (n, tries, 12), (n, tries)
    pick, ok = _first_solved(err)
    return q[jnp.arange(n), pick], ok


def _pelvis_pose(problem: Problem, q):
    """Pelvis position (..., 3) and rpy (..., 3) of configurations q (..., 12)."""
    z = jnp.zeros_like(q)
    pel = kin.walk_tree(problem.robot, STANCE, kin.unstack(q), kin.unstack(z), kin.unstack(z))[0][
        problem.robot.root_body
    ]
    return sp.stack(pel.pos), _rpy_of(pel.rot)


def fixed_guesses(problem: Problem, key, starts, strategy: str, dtype, inputs: GuessInputs):
    """(n, 12, Np) initial control points of a fixed-configuration step for the n starts
    `starts` (an index array), and the IK count.

    The boundary angles are the given ones or random-pose IK (`_boundary_configurations`); the
    interior control points are fitted (least squares, boundaries kept) to configurations along
    the step: for ``line`` the straight line between the boundary angles, for ``arc`` IK along a
    lifted swing-foot arc while the pelvis moves between its boundary poses, with a random
    sideways, forward and vertical excursion at mid-step of its own per start (fold_in(key, i)
    then 2), so that starts differ even where both boundaries are given.
    """
    n = starts.shape[0]
    q0, ok0 = _boundary_configurations(problem, key, starts, 0, dtype, inputs)
    qf, ok1 = _boundary_configurations(problem, key, starts, 1, dtype, inputs)
    s = ARC_S
    bj = jnp.asarray(ARC_BLEND, dtype)[None, :, None]
    if strategy == "line":
        qs = q0[:, None] * (1 - bj) + qf[:, None] * bj  # (n, K, 12)
    elif strategy == "arc":
        swing = _swing_arc(problem, dtype)
        (p0, r0), (p1, r1) = _pelvis_pose(problem, q0), _pelvis_pose(problem, qf)
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, i), 2))(starts)
        u = jax.vmap(lambda k: jax.random.uniform(k, (3,), dtype, -1.0, 1.0))(keys)
        excursion = u * jnp.asarray([0.03, 0.02, 0.02], dtype)[None]  # m, (n, 3)
        bumpj = jnp.asarray(ARC_BUMP, dtype)[None, :, None]
        pel_pos = p0[:, None] * (1 - bj) + p1[:, None] * bj + excursion[:, None] * bumpj
        pel_rpy = r0[:, None] * (1 - bj) + r1[:, None] * bj

        def one(qprev, inputs):
            p, a, sw = inputs
            q, _ = solve_ik(problem, qprev, tuple(p), _rpy_matrix(a), tuple(sw), iters=12)
            return q, q

        def per_start(q0_s, pos_s, rpy_s):
            return jax.lax.scan(one, q0_s, (pos_s, rpy_s, swing))[1]

        qs = jax.vmap(per_start)(q0, pel_pos, pel_rpy)
        qs = qs.at[:, 0].set(q0).at[:, -1].set(qf)
    else:
        raise ValueError(f"unknown init strategy {strategy!r} (line, arc)")
    k = problem.n_free // 12
    lead, tail = (int(f) for f in problem.free_q)
    cols = jnp.zeros((n, 12, k), dtype)
    if lead:
        cols = cols.at[..., 0].set(q0)
    if tail:
        cols = cols.at[..., -1].set(qf)
    b = jnp.asarray(spline.unit_basis(problem.n_ctrl, s)[0], dtype)  # (Np, K)
    rest = jnp.einsum("sjn,nk->skj", problem.ctrl(cols.reshape(n, -1)), b)  # the boundaries' part
    inner = np.arange(lead, k - tail)
    fit = jnp.asarray(_inner_fit_matrix(problem, s, inner), dtype)  # (12 * inner, K * 12)
    x_in = (qs - rest).reshape(n, -1) @ fit.T
    cols = cols.at[..., inner].set(x_in.reshape(n, 12, len(inner)))
    return problem.ctrl(cols.reshape(n, -1)), jnp.sum(ok0 & ok1)


def _inner_fit_matrix(problem: Problem, s, inner) -> np.ndarray:
    """Least-squares map from joint angles (K * 12,) sampled at the normalised times s (K,) to
    the interior parameters (columns `inner` of every joint) of a fixed step, the boundaries
    held."""
    b = spline.unit_basis(problem.n_ctrl, s)[0]  # (Np, K)
    k = problem.n_free // 12
    cols = []
    with jax.ensure_compile_time_eval():  # numbers, though asked for inside a jit
        for j in range(12):
            for c in inner:
                x = np.zeros((12, k))
                x[j, c] = 1.0
                ctrl = np.asarray(problem.ctrl_linear(x.reshape(-1)))
                cols.append((ctrl @ b).T.ravel())
    return np.linalg.pinv(np.stack(cols, 1))


def initial_guesses(problem: Problem, key, starts, strategy: str, dtype=jnp.float32, inputs=None):
    """(n, 12, Np) initial control points for `strategy` ("line" or "arc") of the n starts
    `starts` (`start_indices`), and the IK count.

    Traceable in the problem's numbers when `inputs` (`guess_inputs` of the same problem) are
    given; without them the problem must be concrete, and they are computed here. Start i's
    numbers depend on the others' only through the batch's shape: XLA rounds a batch of 500
    and one of 16 differently in the last bits, so the search (`search.initial_guesses`)
    computes its starts one by one."""
    inputs = guess_inputs(problem) if inputs is None else inputs
    starts = start_indices(starts)
    if not problem.periodic:
        return fixed_guesses(problem, key, starts, strategy, dtype, inputs)
    q0, pos, rpy, n_ok = start_configurations(problem, key, starts, dtype, inputs)
    if strategy == "line":
        return line_guess(problem, q0), n_ok
    if strategy == "arc":
        return arc_guess(problem, q0, pos, rpy), n_ok
    raise ValueError(f"unknown init strategy {strategy!r} (line, arc)")
