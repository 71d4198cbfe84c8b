"""Trajectory export for a controller: a case's best step, or a whole walk from standing to
standing, on a uniform time grid (CSV and NPZ).

A periodic case is exported as ``steps`` consecutive steps: even steps are the stored
left-stance step on the left sole at (step * stride, 0), odd steps its mirror image on the right
sole at (step * stride, -width), as `simulate` walks them. A fixed-configuration step is one
step. Samples lie at t = i / rate from 0 to steps * step_time (inclusive where it falls on the
grid); a sample exactly at a support change belongs to the step that starts there.

A walk (a `jaxwalk walk` folder) is exported as it was planned: the weight shift in double
support, the start step, its periodic steps, the stop step and the weight shift back, on the
same footprints.

Everything comes from the spline and the stance inverse dynamics (`dynamics.stance_dynamics`,
re-checked against MuJoCo C by `jaxwalk verify`), or for the double support from its plan
(`double_support`, re-checked by its `check`), evaluated at the export's own times, so no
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
    ("t", "s", "time from the start of the first exported step (of a walk: its start)"),
    ("step", "", "step index, 0 first (a walk's weight shifts: the step they join)"),
    ("stance", "", "0: left sole in contact, 1: right sole, 2: both (double support)"),
    ("q_<joint>", "rad", "joint angle, one column per leg joint (robot.leg_joints order)"),
    ("qd_<joint>", "rad/s", "joint rate"),
    ("qdd_<joint>", "rad/s^2", "joint acceleration"),
    ("tau_<joint>", "N m", "feed-forward joint torque (inverse dynamics of the plan)"),
    ("com_x, com_y, com_z", "m", "centre of mass, world (first stance sole at the origin)"),
    ("com_vx, com_vy, com_vz", "m/s", "centre-of-mass velocity, world"),
    ("zmp_x, zmp_y", "m", "zero-moment point, world, on the floor"),
    ("force_x, force_y, force_z", "N", "contact force on the stance sole, world"),
    (
        "force_other_x, force_other_y, force_other_z",
        "N",
        "contact force on the other sole, world: zero but in double support, where `force` is "
        "the sole of the step's stance foot and this the other",
    ),
)


CHUNK = 256  # joint states per call of the compiled plan: one program per robot, any length


@functools.partial(jax.jit, static_argnames=("robot",))
def _plan_chunk(robot, q, qd, qdd):
    def com(q):
        return stance_dynamics(robot, q, qd, qdd, "left").com

    out = stance_dynamics(robot, q, qd, qdd, "left")
    com_vel = jax.jvp(com, (q,), (qd,))[1]  # the stance sole is at rest: d com / dt = J qd
    return out.tau, out.wrench[..., :3], out.zmp, out.com, com_vel


def _plan_at(robot, q, qd, qdd):
    """Torques, contact force, ZMP (stance sole frame), COM and its velocity of one left-stance
    step at joint states (K, 12) each (numpy), CHUNK states at a time: an export of any length
    runs the one program (each state's values are its own, whatever else is in the chunk)."""
    k = len(q)
    pad = -k % CHUNK
    # padded with the last state: valid joint angles, so the padding evaluates like the rest
    q, qd, qdd = (np.concatenate([a, np.repeat(a[-1:], pad, 0)]) for a in (q, qd, qdd))
    chunks = [
        _plan_chunk(robot, q[i : i + CHUNK], qd[i : i + CHUNK], qdd[i : i + CHUNK])
        for i in range(0, len(q), CHUNK)
    ]
    return tuple(np.concatenate(column)[:k] for column in zip(*chunks))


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
        "force_other": np.zeros_like(force),
        "joints": np.array(robot.leg_joints),
    }


def _found(walk_dir: Path, given: str) -> Path:
    """A folder walk.json names as it was given to `jaxwalk walk` (relative to where that ran):
    as is, or relative to the walk folder or any folder above it, whichever exists first."""
    path = Path(given)
    if path.is_absolute() or path.is_dir():
        return path
    for base in (walk_dir, *walk_dir.resolve().parents):
        if (base / path).is_dir():
            return base / path
    return path  # missing: read_run names it


def export_walk(walk_dir, *, rate: float) -> dict[str, np.ndarray]:
    """The arrays of `COLUMNS` for a whole planned walk (a `jaxwalk walk` folder): the phases
    of its walk.json, each from its own plan, on the walk's footprints.

    Raises:
        InputError: a folder that is not a walk, or one whose case folders are gone.
    """
    from jaxwalk import double_support

    walk_dir = Path(walk_dir)
    walk = records.read_walk(walk_dir)
    where = walk_dir / "walk.json"
    if "case_dir" not in walk:
        raise io.InputError(f"{where}: missing key 'case_dir' (written by an older jaxwalk walk)")
    case_dir = _found(walk_dir, walk["case_dir"])
    run = records.read_run(case_dir)
    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    robot = load_robot(case.robot)
    folder = _found(walk_dir, walk["startstop"])
    plans = {"periodic": case_dir}
    for kind in ("start", "stop"):
        plans[kind] = folder / f"{case.name}_{kind}"
    ctrl = {k: io.read_npz(d / "best.npz", ("ctrl",))["ctrl"] for k, d in plans.items()}
    kinds = [p["kind"] for p in walk["phases"]]
    spans = [(p["start_s"], p["end_s"]) for p in walk["phases"]]
    t_end = spans[-1][1]
    n = int(np.floor(t_end * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    phase = np.minimum(
        np.searchsorted([a for a, _ in spans], t + 1e-12, side="right") - 1, len(kinds) - 1
    )
    steps_in = [k for k in kinds if k != "weight_shift"]
    n_steps = len(steps_in)
    tf = case.step_time
    parts = []
    step_of = []  # the step (footprints, frame) of each phase
    k = 0
    for kind in kinds:
        step_of.append(min(k, n_steps - 1))
        if kind != "weight_shift":
            k += 1
    shifts_at = [
        t[phase == i] - spans[i][0] for i, kind in enumerate(kinds) if kind == "weight_shift"
    ]
    shifts = ()
    if len(shifts_at) == 2:
        start = io.read_npz(plans["start"] / "best.npz", ("qpos",))
        stop = io.read_npz(plans["stop"] / "best.npz", ("qpos",))
        duration = walk.get("weight_shift_s", spans[0][1] - spans[0][0])
        shifts = double_support.for_walk(
            robot, start, stop, duration, case.constraints,
            times=tuple(np.clip(a, 0.0, duration) for a in shifts_at),
        )  # fmt: skip
    # The steps' joint states from their splines, and their dynamics in one batch (one shape).
    states = {}
    for i, kind in enumerate(kinds):
        if kind != "weight_shift":
            s = np.clip(t[phase == i] - spans[i][0], 0.0, spans[i][1] - spans[i][0])
            states[i] = [np.array(a) for a in spline.evaluate_at(jnp.asarray(ctrl[kind]), s, tf)]
    order = sorted(states)
    joint = [np.concatenate([states[i][j] for i in order]) for j in range(3)]
    dyn = [np.array(a) for a in _plan_at(robot, *joint)]  # tau, force, zmp, com, com_vel
    cuts = np.cumsum([len(states[i][0]) for i in order])[:-1]
    dyn = {i: [np.split(a, cuts)[n] for a in dyn] for n, i in enumerate(order)}
    shift_iter = iter(shifts)
    for i, kind in enumerate(kinds):
        if kind == "weight_shift":
            w = next(shift_iter)
            part = {
                "q": w.qpos[:, robot.leg_qpos], "qd": w.qvel[:, robot.leg_dofs],
                "qdd": w.qacc[:, robot.leg_dofs], "tau": w.tau, "com": w.com,
                "com_vel": w.com_vel, "zmp": w.zmp, "force": w.wrench[:, 0, :3],
                "force_other": w.wrench[:, 1, :3],
            }  # fmt: skip
        else:
            tau, force, zmp, com, com_vel = dyn[i]
            q, qd, qdd = states[i]
            part = {
                "q": q, "qd": qd, "qdd": qdd, "tau": tau, "com": com, "com_vel": com_vel,
                "zmp": zmp, "force": force, "force_other": np.zeros_like(force),
            }  # fmt: skip
        parts.append(part)
    out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    step = np.concatenate([np.full(len(p["q"]), step_of[i]) for i, p in enumerate(parts)])
    odd = step % 2 == 1
    for key in ("q", "qd", "qdd", "tau"):
        out[key][odd] = robot.mirror(out[key][odd])
    for key in ("force", "force_other", "com", "com_vel"):
        out[key][odd] = out[key][odd] @ _S
    out["zmp"][odd, 1] *= -1.0
    offset = np.stack([step * case.stride, -case.width * odd, np.zeros(n)], -1)
    out["com"] = out["com"] + offset
    out["zmp"] = out["zmp"] + offset[:, :2]
    double = np.concatenate(
        [np.full(len(p["q"]), kinds[i] == "weight_shift") for i, p in enumerate(parts)]
    )
    return {
        "t": t,
        "step": step,
        "stance": np.where(double, 2, odd.astype(int)),
        **out,
        "joints": np.array(robot.leg_joints),
    }


def _header(joints) -> list[str]:
    names = ["t", "step", "stance"]
    for prefix in ("q", "qd", "qdd", "tau"):
        names += [f"{prefix}_{j}" for j in joints]
    names += ["com_x", "com_y", "com_z", "com_vx", "com_vy", "com_vz", "zmp_x", "zmp_y"]
    return names + [
        "force_x",
        "force_y",
        "force_z",
        "force_other_x",
        "force_other_y",
        "force_other_z",
    ]


def write_export(arrays: dict[str, np.ndarray], out: Path) -> list[Path]:
    """trajectory.csv (one row per sample, `_header` columns) and trajectory.npz, atomically."""
    table = np.column_stack(
        [arrays["t"], arrays["step"], arrays["stance"]]
        + [
            arrays[k]
            for k in ("q", "qd", "qdd", "tau", "com", "com_vel", "zmp", "force", "force_other")
        ]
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
