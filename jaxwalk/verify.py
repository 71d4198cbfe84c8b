"""Independent re-check of a saved best solution with MuJoCo's C library (results.md rule).

From best.npz alone (qpos, qvel, qacc, tau, wrench, cost) and the robot: mj_inverse gives
qfrc_inverse; the consistency rule qfrc_inverse + S^T joint_friction(qd) = [0_6; tau_full] + J^T W
must hold (joint friction, a constraint force in MuJoCo, is zero for biped12); the stance
site must sit at the origin at rest; the torques and wrench recomputed from qfrc_inverse alone
give the cost again (exact eq. 5) and the constraints that depend on dynamics.
"""

from __future__ import annotations

import mujoco
import numpy as np

from jaxwalk.dynamics import friction_qfrc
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
    zx, zy = -t[:, 1] / f[:, 2], t[:, 0] / f[:, 2]
    h = robot.sole_halfplanes  # n . z <= b - margin, every edge of the sole
    zmp = np.max(h[:, 0] * zx[:, None] + h[:, 1] * zy[:, None] - (h[:, 2] - zmp_margin), 1)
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
    rows = np.r_[0:6, robot.leg_dofs]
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
        # mj_inverse (constraints off) leaves joint friction out; the planned torques hold it
        q = d.qfrc_inverse + friction_qfrc(robot, best["qvel"][i])
        # free-joint and leg rows: locked joints' rows hold their holding torque, not in tau
        err = (full + jac.T @ best["wrench"][i] - q)[rows]
        rule = max(rule, np.abs(err).max() / max(np.abs(q).max(), 1e-9))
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


def via_point_states(robot: Robot, ctrl, step_time: float, n_via: int):
    """Whole-model states at the via points of a saved solution (ctrl (12, Np) from best.npz).

    Built with jaxwalk's spline and stance kinematics (themselves tested against MuJoCo C
    kinematics); everything downstream of the states is MuJoCo C.
    """
    from jaxwalk import spline
    from jaxwalk.kinematics import stance_kinematics

    t = np.linspace(0.0, step_time, n_via)
    q, qd, qdd = (np.asarray(x) for x in spline.evaluate_at(np.asarray(ctrl), t, step_time))
    k = stance_kinematics(robot, q, qd, qdd, "left")
    return t, np.asarray(k.qpos), np.asarray(k.qvel), np.asarray(k.qacc)


def recheck_case(case_dir, *, tol: float | None = None) -> dict:
    """Re-check a saved case with MuJoCo C at its via points and on its dense grid.

    Reads run.json and best.npz only. At the via points (where the optimisation enforces the
    constraints, eq. 16) every group must hold to `tol` (the case's tolerance); on the dense grid
    the excursions between via points are reported, not judged.
    """
    from pathlib import Path

    from jaxwalk import io, records
    from jaxwalk import problem as P
    from jaxwalk.config import CaseConfig
    from jaxwalk.robot import load_robot

    case_dir = Path(case_dir)
    run = records.read_run(case_dir)
    best = io.read_npz(case_dir / "best.npz", (*io.BEST_KEYS, "ctrl"))
    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    tol = case.solver.tol if tol is None else tol
    robot = load_robot(case.robot)
    c = case.constraints
    dense = verify_best(robot, best, constraints=c)
    t, qpos, qvel, qacc = via_point_states(robot, best["ctrl"], case.step_time, case.n_via)
    via = {
        "t": t,
        "qpos": qpos,
        "qvel": qvel,
        "qacc": qacc,
        "cost": best["cost"],
        "tau": np.zeros((len(t), 12)),
        "wrench": np.zeros((len(t), 6)),
    }
    # tau and wrench at the via points from mj_inverse alone (split by its free-joint rows)
    at_via = verify_best(robot, via)
    via["tau"], via["wrench"] = at_via["tau_c"], at_via["wrench_c"]
    limits = constraint_check(
        robot,
        via,
        at_via["tau_c"],
        at_via["wrench_c"],
        zmp_margin=c.zmp_margin,
        friction=c.friction,
        torsion_radius=c.torsion_radius,
        knee_distance=c.knee_distance,
        ankle_distance=c.ankle_distance,
    )
    # swing sole: on its footprints at rest at both ends; outline above the virtual floor
    m = robot.mj_model
    d = mujoco.MjData(m)
    problem = P.make_problem(robot, case)
    pt = robot.sole["right"]
    floor, pose = (
        0.0,
        {"position": 0.0, "orientation": 0.0, "velocity": 0.0, "angular_velocity": 0.0},
    )
    for i in range(len(t)):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        rot = d.xmat[pt.body].reshape(3, 3)
        x = d.xpos[pt.body] + rot @ pt.offset
        corners = x[:, None] + (rot @ pt.rot) @ robot.sole_corners.T  # (3, 8)
        f = np.asarray(P.virtual_floor(problem, corners[0], corners[1]))
        floor = max(floor, float(np.max(f - corners[2])))
        if i in (0, len(t) - 1):
            target = problem.start if i == 0 else problem.end
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jp, jr, x, pt.body)
            pose["position"] = max(pose["position"], float(np.abs(x - target).max()))
            pose["orientation"] = max(
                pose["orientation"], float(np.abs(rot @ pt.rot - np.eye(3)).max())
            )
            pose["velocity"] = max(pose["velocity"], float(np.abs(jp @ qvel[i]).max()))
            pose["angular_velocity"] = max(
                pose["angular_velocity"], float(np.abs(jr @ qvel[i]).max())
            )
    at_via_points = {
        **limits,
        "floor": max(floor, 0.0),
        **{f"swing_{k}": v for k, v in pose.items()},
    }
    ok = (
        dense["consistency_rule_max_rel"] < 1e-9
        and dense["cost_rel_diff"] < 0.01
        and max(at_via_points.values()) <= tol
    )
    return {
        "case": case.name,
        "passed": bool(ok),
        "tol": tol,
        "via_points": len(t),
        "consistency_rule_max_rel": dense["consistency_rule_max_rel"],
        "stance_site_max_offset_m": dense["stance_site_max_offset_m"],
        "cost_saved": dense["cost_saved"],
        "cost_from_mj_inverse": dense["cost_from_mj_inverse"],
        "cost_rel_diff": dense["cost_rel_diff"],
        "violations_at_via_points": at_via_points,
        "violations_between_via_points": dense.get("c_violations", {}),
    }
