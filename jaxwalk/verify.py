"""Independent re-check of a saved best solution with MuJoCo's C library (results.md rule).

From best.npz alone (qpos, qvel, qacc, tau, wrench, cost) and the robot: mj_inverse gives
qfrc_inverse; the consistency rule qfrc_inverse = [0_6; tau_full] + J^T W must hold; the stance
site must sit at the origin at rest; the torques and wrench recomputed from qfrc_inverse alone
give the cost again (exact eq. 5) and the constraints that depend on dynamics.
"""

from __future__ import annotations

import mujoco
import numpy as np

from jaxwalk.robot import Robot


def _trapz(y, t):
    return float(np.sum((y[1:] + y[:-1]) * np.diff(t)) / 2)


def constraint_check(
    robot: Robot,
    best: dict,
    tau,
    wrench,
    *,
    zmp_margin: float,
    friction: float,
    torsion_radius: float,
    knee_distance: float,
    ankle_distance: float,
    swing: str = "right",
) -> dict:
    """Largest violation of the dynamic and kinematic limits, from MuJoCo C quantities alone.

    On every sample of best.npz (a dense grid: the optimiser enforces them at the via points
    only, so small excursions between via points are expected and reported as they are).
    """
    m = robot.mj_model
    d = mujoco.MjData(m)
    q = np.asarray(best["qpos"])[:, robot.leg_qpos]
    qd = np.asarray(best["qvel"])[:, robot.leg_dofs]
    lo, hi = robot.angle_limit.T
    tlo, thi = robot.torque_limit.T
    f, t = wrench[:, :3], wrench[:, 3:]
    shear = np.hypot(f[:, 0], f[:, 1])
    rear, front, hw = robot.sole_rect
    zx, zy = -t[:, 1] / f[:, 2], t[:, 0] / f[:, 2]
    zmp = np.max(
        np.stack(
            [zx - (front - zmp_margin), (-rear + zmp_margin) - zx, np.abs(zy) - (hw - zmp_margin)]
        ),
        0,
    )
    dist_k, dist_a = [], []
    for i in range(len(q)):
        d.qpos[:] = best["qpos"][i]
        mujoco.mj_kinematics(m, d)

        def point(name):
            pt = robot.collision[name]
            return d.xpos[pt.body] + d.xmat[pt.body].reshape(3, 3) @ pt.offset

        dist_k.append(np.linalg.norm(point("left_knee") - point("right_knee")))
        dist_a.append(np.linalg.norm(point("left_ankle") - point("right_ankle")))
    return {
        "joint_angle": float(max(np.max(q - hi), np.max(lo - q), 0.0)),
        "joint_speed": float(max(np.max(np.abs(qd) - robot.speed_limit), 0.0)),
        "joint_torque": float(max(np.max(tau - thi), np.max(tlo - tau), 0.0)),
        "friction": float(
            max(np.max(shear + np.abs(t[:, 2]) / torsion_radius - friction * f[:, 2]), 0.0)
        ),
        "zmp": float(max(np.max(zmp), 0.0)),
        "self_collision": float(
            max(knee_distance - min(dist_k), ankle_distance - min(dist_a), 0.0)
        ),
    }


def verify_best(robot: Robot, best: dict, *, stance: str = "left", constraints=None) -> dict:
    """Recompute with mj_inverse / mj_jacSite / mj_kinematics. Returns a dict of checks."""
    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    d = mujoco.MjData(m)
    pt = robot.sole[stance]
    t = np.asarray(best["t"])
    n = len(t)
    rule, pinned, pinned_v = 0.0, 0.0, 0.0
    tau_c = np.zeros((n, 12))
    wrench_c = np.zeros((n, 6))
    for i in range(n):
        d.qpos[:], d.qvel[:], d.qacc[:] = best["qpos"][i], best["qvel"][i], best["qacc"][i]
        mujoco.mj_inverse(m, d)
        x = d.xpos[pt.body] + d.xmat[pt.body].reshape(3, 3) @ pt.offset
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, jr, x, pt.body)
        jac = np.vstack([jp, jr])
        full = np.zeros(m.nv)
        full[robot.leg_dofs] = best["tau"][i]
        q = d.qfrc_inverse
        rule = max(
            rule, np.abs(full + jac.T @ best["wrench"][i] - q).max() / max(np.abs(q).max(), 1e-9)
        )
        pinned = max(pinned, np.abs(x).max())
        pinned_v = max(pinned_v, np.abs(jac @ d.qvel).max())
        # independent split: the 6 free-joint rows give W, the leg rows then give tau
        w = np.linalg.solve(jac[:, :6].T, q[:6])
        wrench_c[i] = w
        tau_c[i] = q[robot.leg_dofs] - jac[:, robot.leg_dofs].T @ w
    power = np.maximum(np.asarray(best["qvel"])[:, robot.leg_dofs] * tau_c, 0.0)
    cost_c = _trapz(power.sum(1), t)
    cost = float(best["cost"])
    limits = {}
    if constraints is not None:
        c = constraints
        limits = {
            "c_violations": constraint_check(
                robot,
                best,
                tau_c,
                wrench_c,
                zmp_margin=c.zmp_margin,
                friction=c.friction,
                torsion_radius=c.torsion_radius,
                knee_distance=c.knee_distance,
                ankle_distance=c.ankle_distance,
            )
        }
    return {
        **limits,
        "samples": n,
        "consistency_rule_max_rel": float(rule),
        "stance_site_max_offset_m": float(pinned),
        "stance_site_max_velocity": float(pinned_v),
        "cost_from_mj_inverse": cost_c,
        "cost_saved": cost,
        "cost_rel_diff": abs(cost_c - cost) / max(abs(cost), 1e-9),
        "tau_max_diff": float(np.abs(tau_c - best["tau"]).max()),
        "wrench_max_diff": float(np.abs(wrench_c - best["wrench"]).max()),
        "tau_c": tau_c,
        "wrench_c": wrench_c,
    }
