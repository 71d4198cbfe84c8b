"""Trajectory export for a controller: a case's best step on a uniform time grid (CSV and NPZ).

A periodic case is exported as ``steps`` consecutive steps: even steps are the stored
left-stance step on the left sole at (step * stride, 0), odd steps its mirror image on the right
sole at (step * stride, -width), as `simulate` walks them. A fixed-configuration step is one
step. Samples lie at t = i / rate from 0 to steps * step_time (inclusive where it falls on the
grid); a sample exactly at a support change belongs to the step that starts there.

Everything comes from the spline and the stance inverse dynamics (`dynamics.stance_dynamics`,
re-checked against MuJoCo C by `jaxwalk verify`), evaluated at the export's own times, so no
quantity is interpolated. The columns are documented in `COLUMNS` (and docs/results.md).
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import io, records, spline
from jaxwalk.config import CaseConfig
from jaxwalk.dynamics import stance_dynamics
from jaxwalk.robot import load_robot

_S = np.diag([1.0, -1.0, 1.0])  # the left/right mirror (reflection of y)

COLUMNS = (
    ("t", "s", "time from the start of the first exported step"),
    ("step", "", "step index, 0 first"),
    ("stance", "", "0: left sole in contact, 1: right sole"),
    ("q_<joint>", "rad", "joint angle, one column per leg joint (robot.leg_joints order)"),
    ("qd_<joint>", "rad/s", "joint rate"),
    ("qdd_<joint>", "rad/s^2", "joint acceleration"),
    ("tau_<joint>", "N m", "feed-forward joint torque (inverse dynamics of the plan)"),
    ("com_x, com_y, com_z", "m", "centre of mass, world (first stance sole at the origin)"),
    ("com_vx, com_vy, com_vz", "m/s", "centre-of-mass velocity, world"),
    ("zmp_x, zmp_y", "m", "zero-moment point, world, on the floor"),
    ("force_x, force_y, force_z", "N", "contact force on the stance sole, world"),
)


@functools.partial(jax.jit, static_argnames=("robot",))
def _plan_at(robot, q, qd, qdd):
    """Torques, contact force, ZMP (stance sole frame), COM and its velocity of one left-stance
    step at joint states (K, 12) each."""

    def com(q):
        return stance_dynamics(robot, q, qd, qdd, "left").com

    out = stance_dynamics(robot, q, qd, qdd, "left")
    com_vel = jax.jvp(com, (q,), (qd,))[1]  # the stance sole is at rest: d com / dt = J qd
    return out.tau, out.wrench[..., :3], out.zmp, out.com, com_vel


def export_trajectory(case_dir, *, rate: float, steps: int) -> dict[str, np.ndarray]:
    """The arrays of `COLUMNS` (and ``joints``) for ``steps`` steps of a case's best step.

    Raises:
        InputError: a folder that is not a complete case, or ``steps`` > 1 for a
            fixed-configuration step (naming the file and key).
    """
    case_dir = Path(case_dir)
    run = records.read_run(case_dir)
    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    if not case.periodic and steps != 1:
        raise io.InputError(
            f"{case_dir / 'run.json'}: key 'config.periodic' is false: a fixed-configuration "
            f"step is one step, --steps must be 1 (got {steps})"
        )
    ctrl = io.read_npz(case_dir / "best.npz", ("ctrl",))["ctrl"]
    robot = load_robot(case.robot)
    tf = case.step_time
    n = int(np.floor(steps * tf * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    step = np.minimum(np.floor(t / tf + 1e-12).astype(int), steps - 1)
    s = np.clip(t - step * tf, 0.0, tf)  # time into its own step
    q, qd, qdd = (np.array(a) for a in spline.evaluate_at(jnp.asarray(ctrl), s, tf))
    tau, force, zmp, com, com_vel = (np.array(a) for a in _plan_at(robot, q, qd, qdd))
    odd = step % 2 == 1
    for a in (q, qd, qdd, tau):
        a[odd] = robot.mirror(a[odd])
    for a in (force, com, com_vel):
        a[odd] = a[odd] @ _S
    zmp[odd, 1] *= -1.0
    offset = np.stack([step * case.stride, -case.width * odd, np.zeros(n)], -1)
    com = com + offset
    zmp = zmp + offset[:, :2]
    return {
        "t": t,
        "step": step,
        "stance": odd.astype(int),
        "q": q,
        "qd": qd,
        "qdd": qdd,
        "tau": tau,
        "com": com,
        "com_vel": com_vel,
        "zmp": zmp,
        "force": force,
        "joints": np.array(robot.leg_joints),
    }


def _header(joints) -> list[str]:
    names = ["t", "step", "stance"]
    for prefix in ("q", "qd", "qdd", "tau"):
        names += [f"{prefix}_{j}" for j in joints]
    names += ["com_x", "com_y", "com_z", "com_vx", "com_vy", "com_vz", "zmp_x", "zmp_y"]
    return names + ["force_x", "force_y", "force_z"]


def write_export(arrays: dict[str, np.ndarray], out: Path) -> list[Path]:
    """trajectory.csv (one row per sample, `_header` columns) and trajectory.npz, atomically."""
    table = np.column_stack(
        [arrays["t"], arrays["step"], arrays["stance"]]
        + [arrays[k] for k in ("q", "qd", "qdd", "tau", "com", "com_vel", "zmp", "force")]
    )
    header = ",".join(_header(arrays["joints"]))
    lines = [header] + [
        ",".join([f"{r[0]:.6f}", str(int(r[1])), str(int(r[2]))] + [f"{v:.9g}" for v in r[3:]])
        for r in table
    ]
    npz = {k: v for k, v in arrays.items() if k != "joints"}
    return [
        io.write_text(out / "trajectory.csv", "\n".join(lines) + "\n"),
        io.write_npz(out / "trajectory.npz", **npz, joints=arrays["joints"].astype("U")),
    ]
