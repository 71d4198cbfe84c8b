"""The baseline: a capture-point (DCM) walking pattern (Englsberger et al. 2011, paper ref. [4]).

For the same stride l, width w and step time t_f as an optimised case, with instantaneous support
exchange as in the optimisation:

- ZMP reference: constant on each footprint (the centre of the sole rectangle);
- capture point (DCM) xi = x + xd / omega, omega = sqrt(g / z_c), and COM x of the linear
  inverted pendulum at constant height z_c: ``xi_dot = omega (xi - p)``, ``x_dot = omega (xi - x)``.
  For endless periodic walking both have closed forms on a step (``lipm_step``): xi(t) =
  p + (xi_0 - p) e^{omega t}, x(t) = p + (xi_0 - p) e^{omega t} / 2 + c e^{-omega t}, with xi_0 and
  c chosen so that the next step is this one's mirror image on the next footprint;
- a smooth swing-foot path (quintic in x, a 64 s^3 (1 - s)^3 bump in z, zero velocity and
  acceleration at both ends), pelvis upright;
- joint trajectories by inverse kinematics of those task references (the pelvis is moved until
  the whole-body COM is on the reference), fitted by the same periodic B-spline as the optimised
  gait, so the torques, ZMP and exact cost come out of the same inverse dynamics.

The plan is executed by the same stabiliser in the same simulation (``jaxwalk.simulate``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk.config import CaseConfig

__all__ = ["CapturePointPattern", "lipm_step", "swing_path", "baseline_plan"]

G = 9.81


@dataclasses.dataclass(frozen=True)
class CapturePointPattern:
    """One step of the periodic capture-point pattern, left stance sole at the origin.

    Attributes:
        t: (K,) s. zmp: (K, 2) m. dcm: (K, 2) m. com: (K, 3) m. com_vel: (K, 3) m/s.
        com_acc: (K, 3) m/s^2. omega: 1/s. z_c: COM height, m.
    """

    t: np.ndarray
    zmp: np.ndarray
    dcm: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    omega: float
    z_c: float


def lipm_step(
    stride: float, width: float, step_time: float, z_c: float, zmp=(0.0, 0.0), t=None
) -> CapturePointPattern:
    """The periodic LIPM / capture-point solution of one step (module docstring).

    Args:
        stride: l, m: the next stance sole is at (l, -width).
        width: w, m.
        step_time: t_f, s.
        z_c: constant COM height, m.
        zmp: (2,) the ZMP on the stance sole, m (e.g. the centre of the sole rectangle).
        t: sample times (K,), default 401 samples over [0, t_f].
    """
    w0 = float(np.sqrt(G / z_c))
    b = float(np.exp(w0 * step_time))
    px, py = float(zmp[0]), float(zmp[1])
    # Next stance sole at (l, -w), this step mirrored in y: xi(T) = (l, -w) + (xi0_x, -xi0_y).
    xi0 = np.array([px + stride / (b - 1.0), (py * (b - 1.0) - width) / (b + 1.0)])
    a = xi0 - np.array([px, py])
    # x(T) = (l, -w) + (x0_x, -x0_y), with x(t) = p + a e^{wt} / 2 + c e^{-wt}:
    cx = (stride + a[0] * (1.0 - b) / 2.0) / (1.0 / b - 1.0)
    cy = (-width - 2.0 * py - a[1] * (1.0 + b) / 2.0) / (1.0 / b + 1.0)
    c = np.array([cx, cy])
    t = np.linspace(0.0, step_time, 401) if t is None else np.asarray(t, float)
    e, f = np.exp(w0 * t)[:, None], np.exp(-w0 * t)[:, None]
    p = np.array([px, py])
    dcm = p + a * e
    com = p + a * e / 2.0 + c * f
    vel = w0 * (a * e / 2.0 - c * f)
    acc = w0**2 * (a * e / 2.0 + c * f)
    k = len(t)
    return CapturePointPattern(
        t=t,
        zmp=np.broadcast_to(p, (k, 2)).copy(),
        dcm=dcm,
        com=np.column_stack([com, np.full(k, z_c)]),
        com_vel=np.column_stack([vel, np.zeros(k)]),
        com_acc=np.column_stack([acc, np.zeros(k)]),
        omega=w0,
        z_c=float(z_c),
    )


def swing_path(stride: float, width: float, height: float, s) -> np.ndarray:
    """Swing sole position (K, 3) at phase s in [0, 1]: from (-l, -w, 0) to (l, -w, 0)."""
    s = np.asarray(s, float)
    sigma = 10 * s**3 - 15 * s**4 + 6 * s**5
    z = height * 64.0 * s**3 * (1.0 - s) ** 3
    return np.column_stack([-stride + 2.0 * stride * sigma, np.full_like(s, -width), z])


def baseline_plan(
    case: CaseConfig,
    *,
    z_c: float,
    swing_height: float = 0.06,
    n_ctrl: int = 20,
    n_samples: int = 81,
    config_path=None,
) -> tuple[dict, CapturePointPattern, dict]:
    """The capture-point gait for ``case``'s stride, width and step time, as a plan.

    Args:
        case: the optimised case (its gait and constraint settings are used).
        z_c: COM height of the pattern, m.
        swing_height: peak swing-sole height, m.
        n_ctrl: control points per joint of the fitted periodic B-spline.
        n_samples: IK samples over the step.

    Returns:
        (plan: best.npz-like arrays from the same inverse dynamics as the optimised gait, the
        pattern, info: IK and fit residuals, limit use).
    """
    from jaxwalk import guess, search
    from jaxwalk import kinematics as kin
    from jaxwalk import problem as P
    from jaxwalk.spline import basis, evaluate

    fit_case = dataclasses.replace(case, name=f"{case.name}_capture_point", n_ctrl=n_ctrl)
    problem = search.prepare(fit_case, config_path)
    robot = problem.robot
    rear, front, _ = robot.sole_rect
    t = np.linspace(0.0, case.step_time, n_samples)
    pattern = lipm_step(
        case.stride, case.width, case.step_time, z_c, zmp=((front - rear) / 2.0, 0.0), t=t
    )
    swing = swing_path(case.stride, case.width, swing_height, t / case.step_time)

    eye = jnp.eye(3)

    def com_of(q):
        z = jnp.zeros(12, q.dtype)
        return kin.stance_kinematics(robot, q, z, z, P.STANCE).com

    def solve(q0, pelvis, target):
        return guess.solve_ik(problem, q0, pelvis, eye, target)

    solve_all = jax.jit(jax.vmap(solve))
    com_all = jax.jit(jax.vmap(com_of))
    q = jnp.tile(jnp.asarray(guess._initial_q(problem, jnp.float64)), (n_samples, 1))
    com_ref = jnp.asarray(pattern.com)
    # The pelvis is at the reference COM plus a fixed offset; iterate on the whole-body COM.
    pelvis = com_ref + jnp.array([0.0, 0.0, 0.1])
    swing_j = jnp.asarray(swing)
    for _ in range(6):
        q, res = solve_all(q, pelvis, swing_j)
        pelvis = pelvis + (com_ref - com_all(q))
    q, res = solve_all(q, pelvis, swing_j)
    com_err = np.asarray(jnp.linalg.norm(com_all(q) - com_ref, axis=-1))

    # Least-squares fit of the periodic spline (affine in the free parameters).
    bt = jnp.asarray(basis(n_ctrl, t, case.step_time)[0])  # (Np, K) positions

    def sampled(x):
        return jnp.einsum("pk,jp->kj", bt, problem.ctrl(x))

    x0 = jnp.zeros(12 * (n_ctrl - 3))
    jac = jax.jacfwd(lambda x: sampled(x).reshape(-1))(x0)
    off = sampled(x0).reshape(-1)
    x, *_ = jnp.linalg.lstsq(jac, jnp.asarray(q).reshape(-1) - off)
    ctrl = problem.ctrl(x)
    fit = np.asarray(sampled(x) - q)
    plan = search.best_trajectory(problem, ctrl)
    qs, qds, _ = evaluate(ctrl, problem.dense_basis)
    speed = np.abs(np.asarray(qds)) / robot.speed_limit
    tau = np.asarray(plan["tau"])
    torque = np.max(np.maximum(tau / robot.torque_limit[:, 1], tau / robot.torque_limit[:, 0]))
    info = {
        "z_c": float(z_c),
        "omega": pattern.omega,
        "swing_height": swing_height,
        "n_ctrl": n_ctrl,
        "ik_residual_max": float(np.max(np.asarray(res))),
        "com_error_max": float(com_err.max()),
        "fit_residual_max": float(np.abs(fit).max()),
        "speed_limit_use_max": float(speed.max()),
        "torque_limit_use_max": float(torque),
        "planned_cost": float(plan["cost"]),
    }
    return plan, pattern, info
