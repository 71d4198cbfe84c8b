"""Closed-loop execution of a planned step in MuJoCo (paper Sections V and VI-B).

The robot stands on a floor with contacts (MuJoCo C through the Python bindings) and walks N steps
by chaining the planned step and its left/right mirror image. Each control tick (one physics step):

1. the references of the current step (COM, swing-sole pose and twist, pelvis orientation, ZMP,
   feed-forward torques) are read off the plan, mirrored on odd steps and moved to the step's
   footprint; across a support change the desired ZMP is blended quickly (``zmp_blend``) from
   the old step's last value to the new step's, as in Section V;
2. the ZMP is measured from the simulated contact forces of both soles (force-sensor noise
   added), the COM from the simulated bodies;
3. the balance controller of eq. 20 modifies the COM velocity,
   ``xc_dot = xd_dot - k_p (p_d - p) + k_c (x_d - x)`` (horizontal components);
4. a closed-loop inverse kinematics on the nominal model tracks the stance sole (held on its
   footprint), the modified COM, the swing-sole pose and the pelvis orientation, giving joint
   references q_d, qd_d;
5. joint position servos with the planned torques as feed-forward,
   ``tau = tau_ff + K_p (q_d - q) + K_d (qd_d - qd)``, clipped to the torque limits. The damping
   part is MuJoCo joint damping, integrated implicitly (``implicitfast``), so stiff gains stay
   stable at the 0.5 ms step.

Model errors (each a setting of ``ModelErrors``): link masses and inertias scaled by random
factors, elastic joints between motor and link (a motor inertia on a spring; the servo then acts
on the motor, with the usual spring-deflection feed-forward ``theta_d = q_d + tau_ff / K``),
force-sensor noise, and a push on the pelvis.

The energy actually spent is eq. 5 on the simulated joint torques and velocities, step by step
(``positive_work``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from jaxwalk.robot import Robot

__all__ = [
    "Gains",
    "ModelErrors",
    "SimResult",
    "SimSettings",
    "Reference",
    "StepSequence",
    "positive_work",
    "sim_model",
    "simulate",
]

G = 9.81
_S = np.diag([1.0, -1.0, 1.0])  # the left/right mirror (reflection of y)


@dataclasses.dataclass(frozen=True)
class Gains:
    """Controller gains.

    Attributes:
        servo_kp: joint position gain, N m/rad.
        servo_kd: joint velocity gain, N m s/rad.
        k_p: ZMP gain of eq. 20, 1/s.
        k_c: COM gain of eq. 20, 1/s (stable for k_c > k_p > 0 on the linear inverted pendulum).
            The defaults were chosen by `jaxwalk bench stabiliser` on the paper case with the
            5 ms blend (results/bench/stabiliser_5ms): the paper's optimum and its
            capture-point baseline walked every step of 11 of 11 walks each (nominal and 10
            perturbed) with (1, 1.5), (1, 2), (2, 3) and (2, 6), and the optimum used the least
            energy at (2, 3), 7.7 J per step (the Berkeley Humanoid's gains too). With the
            earlier 30 ms blend (results/bench/stabiliser.md) only k_c / k_p = 1.5 walked all,
            (1, 1.5) best at 9.0 J, and (2, 6) let the sway grow until it fell. Another robot
            needs its own.
        clik: closed-loop IK error gain, 1/s.
        zmp_blend: duration of the desired-ZMP interpolation after a support change, s (the
            paper's fast interpolation; 0: an instant switch). For that long the desired ZMP
            lies partly under the foot that is lifting off, and the balancer pushes the COM
            toward it: 30 ms cost the Berkeley Humanoid 0.5-0.6 J on every step after the
            first (measured, nominal: 3.84-3.99 J per step against 3.20-3.32 J at 5 ms, the
            plan 2.99 J), and biped12's paper optimum 9.0 against 7.7 J per step over the
            stabiliser grids' walks (30 ms with (1, 1.5), 5 ms with (2, 3)). 5 ms keeps a
            smooth hand-over.
        balance: False turns eq. 20 off (x_c = x_d): plain joint tracking with feed-forward.
        footstep_correction: land each swing foot on its planned footprint in the world, not
            at the planned distance from where the stance foot really stands: the offset of
            the stance foot from its footprint is taken out of the swing sole's reference
            over the step (a smoothstep in time, so no reference jumps), and half of it out of
            the COM's, which sits between the feet. Without it the landing errors of the steps
            add up (with the default model errors, 1-8 cm after 12 steps). On the Berkeley
            Humanoid it makes the lateral sway grow from step to step (its best step fell in
            the 11th with it and walks 12 of 12 at a steady cost without it, its stance foot
            3.1 cm beside its footprint after 10 steps): `jaxwalk bench stabiliser
            --footstep-correction on,off` says which a robot needs.
    """

    servo_kp: float = 1500.0
    servo_kd: float = 40.0
    k_p: float = 2.0
    k_c: float = 3.0
    clik: float = 100.0
    zmp_blend: float = 0.005
    balance: bool = True
    footstep_correction: bool = True


@dataclasses.dataclass(frozen=True)
class ModelErrors:
    """What the simulated robot gets wrong relative to the planning model.

    Attributes:
        mass: each link's mass is scaled by a factor drawn uniformly from 1 +- mass.
        inertia: each link's rotational inertia is scaled by a factor from 1 +- inertia.
        joint_stiffness: elastic joints between motor and link, N m/rad; 0: rigid joints.
        joint_damping: damping of the elastic element, N m s/rad.
        force_noise: standard deviation of the force-sensor noise per force component, N.
        torque_noise: standard deviation per sensor torque component, N m.
        push: horizontal force on the pelvis, N (x, y).
        push_time: when the push starts, s from the start of the walk.
        push_duration: how long it lasts, s.
    """

    mass: float = 0.0
    inertia: float = 0.0
    joint_stiffness: float = 0.0
    joint_damping: float = 2.0
    force_noise: float = 0.0
    torque_noise: float = 0.0
    push: tuple[float, float] = (0.0, 0.0)
    push_time: float = 0.0
    push_duration: float = 0.1


DEFAULT_ERRORS = ModelErrors(
    mass=0.10, inertia=0.10, joint_stiffness=10000.0, force_noise=2.0, torque_noise=0.2
)
"""The default perturbed trial: +-10% masses and inertias, elastic joints of 10^4 N m/rad (in
the range of harmonic drives with torque sensors), 2 N / 0.2 N m force-sensor noise."""


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """One closed-loop execution.

    Attributes:
        steps: steps to walk.
        timestep: physics and control step, s.
        gains: controller gains.
        errors: model errors of this execution.
        seed: seed of the random model errors and sensor noise.
        fall_height: the walk counts as fallen when the pelvis drops below this fraction of its
            starting height, or tilts more than ``fall_tilt`` rad.
        fall_tilt: see ``fall_height``.
        record_every: keep every n-th tick in the recorded arrays.
        settle: seconds the controller goes on holding the last step's final references after
            the last step (a walk that ends standing still); its work is ``SimResult.settle_cost``.
    """

    steps: int = 10
    timestep: float = 0.0005
    gains: Gains = Gains()
    errors: ModelErrors = ModelErrors()
    seed: int = 0
    fall_height: float = 0.75
    fall_tilt: float = 0.6
    record_every: int = 4
    settle: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# --- the plan as references -------------------------------------------------------------------


def _mirror_qpos(robot: Robot, qpos: np.ndarray) -> np.ndarray:
    """Left/right mirror of whole-model qpos (..., nq): base y and roll/yaw flip, legs swap."""
    out = np.array(qpos, dtype=float)
    out[..., 1] *= -1.0
    out[..., 4] *= -1.0  # quaternion (w, x, y, z) of S R S: x and z flip
    out[..., 6] *= -1.0
    out[..., robot.leg_qpos] = robot.mirror(np.asarray(qpos)[..., robot.leg_qpos])
    return out


def _mirror_qvel(robot: Robot, qvel: np.ndarray) -> np.ndarray:
    """Mirror of whole-model qvel (..., nv): linear y flips, angular (local) x and z flip."""
    out = np.array(qvel, dtype=float)
    out[..., 1] *= -1.0
    out[..., 3] *= -1.0
    out[..., 5] *= -1.0
    out[..., robot.leg_dofs] = robot.mirror(np.asarray(qvel)[..., robot.leg_dofs])
    return out


def _mirror_rot(r: np.ndarray) -> np.ndarray:
    return _S @ r @ _S


def _mirror_ang(w: np.ndarray) -> np.ndarray:
    return w * np.array([-1.0, 1.0, -1.0])


@dataclasses.dataclass(frozen=True, eq=False)
class Reference:
    """The plan of one step, left stance, as task-space references (K samples).

    Odd steps use the mirror image (``step``). World frame of the plan: stance sole at the origin.

    Attributes:
        t: (K,) s. qpos: (K, nq). qvel: (K, nv). tau: (K, 12) feed-forward, N m.
        com, com_vel: (K, 3) m, m/s. zmp: (K, 2) m, in the stance sole frame (= plan world).
        swing_pos: (K, 3). swing_rot: (K, 3, 3). swing_vel: (K, 6) linear then angular, world.
        pelvis_rot: (K, 3, 3). pelvis_omega: (K, 3) world.
        stride, width, step_time: the gait, m, m, s.
    """

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    tau: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    zmp: np.ndarray
    swing_pos: np.ndarray
    swing_rot: np.ndarray
    swing_vel: np.ndarray
    pelvis_rot: np.ndarray
    pelvis_omega: np.ndarray
    stride: float
    width: float
    step_time: float

    @classmethod
    def from_plan(cls, robot: Robot, plan: dict, stride: float, width: float) -> Reference:
        """Task-space references of a best.npz-like plan, by MuJoCo C forward kinematics."""
        m = control_model(robot)
        d = mujoco.MjData(m)
        qpos, qvel = np.asarray(plan["qpos"], float), np.asarray(plan["qvel"], float)
        k = len(qpos)
        site = _site_of(m, "right")
        out = {n: [] for n in ("com", "cv", "sp", "sr", "sv", "pr", "pw")}
        jc = np.zeros((3, m.nv))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for i in range(k):
            d.qpos[:] = qpos[i]
            d.qvel[:] = qvel[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSubtreeCom(m, d, jc, robot.root_body)
            out["com"].append(d.subtree_com[robot.root_body].copy())
            out["cv"].append(jc @ qvel[i])
            mujoco.mj_jacSite(m, d, jp, jr, site)
            out["sp"].append(d.site_xpos[site].copy())
            out["sr"].append(d.site_xmat[site].reshape(3, 3).copy())
            out["sv"].append(np.concatenate([jp @ qvel[i], jr @ qvel[i]]))
            mujoco.mj_jacBody(m, d, jp, jr, robot.root_body)
            out["pr"].append(d.xmat[robot.root_body].reshape(3, 3).copy())
            out["pw"].append(jr @ qvel[i])
        t = np.asarray(plan["t"], float)
        return cls(
            t=t,
            qpos=qpos,
            qvel=qvel,
            tau=np.asarray(plan["tau"], float),
            com=np.array(out["com"]),
            com_vel=np.array(out["cv"]),
            zmp=np.asarray(plan["zmp"], float),
            swing_pos=np.array(out["sp"]),
            swing_rot=np.array(out["sr"]),
            swing_vel=np.array(out["sv"]),
            pelvis_rot=np.array(out["pr"]),
            pelvis_omega=np.array(out["pw"]),
            stride=float(stride),
            width=float(width),
            step_time=float(t[-1]),
        )

    def offset(self, step: int) -> np.ndarray:
        """World position of step ``step``'s stance sole: (step * stride, -width on odd, 0)."""
        return np.array([step * self.stride, -self.width * (step % 2), 0.0])

    def at(
        self, robot: Robot, step: int, s: float, anchor: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """References at time ``s`` into step ``step``, in the world (linear interpolation),
        for a stance sole at ``anchor`` (3,) (default: the planned footprint ``offset(step)``)."""
        s = min(max(s, 0.0), self.step_time)
        i = int(min(np.searchsorted(self.t, s, side="right") - 1, len(self.t) - 2))
        a = (s - self.t[i]) / (self.t[i + 1] - self.t[i])

        def lerp(x):
            return (1.0 - a) * x[i] + a * x[i + 1]

        r = {
            "com": lerp(self.com),
            "com_vel": lerp(self.com_vel),
            "zmp": np.append(lerp(self.zmp), 0.0),
            "swing_pos": lerp(self.swing_pos),
            "swing_rot": _orthonormal(lerp(self.swing_rot)),
            "swing_vel": lerp(self.swing_vel),
            "pelvis_rot": _orthonormal(lerp(self.pelvis_rot)),
            "pelvis_omega": lerp(self.pelvis_omega),
            "tau": lerp(self.tau),
            "q": lerp(self.qpos[:, robot.leg_qpos]),
        }
        if step % 2:
            for key in ("com", "com_vel", "zmp", "swing_pos"):
                r[key] = _S @ r[key]
            r["swing_vel"] = np.concatenate(
                [_S @ r["swing_vel"][:3], _mirror_ang(r["swing_vel"][3:])]
            )
            r["swing_rot"] = _mirror_rot(r["swing_rot"])
            r["pelvis_rot"] = _mirror_rot(r["pelvis_rot"])
            r["pelvis_omega"] = _mirror_ang(r["pelvis_omega"])
            r["tau"] = robot.mirror(r["tau"])
            r["q"] = robot.mirror(r["q"])
        o = self.offset(step) if anchor is None else anchor
        for key in ("com", "zmp", "swing_pos"):
            r[key] = r[key] + o
        return r


@dataclasses.dataclass(frozen=True, eq=False)
class StepSequence:
    """Different plans step after step, read by `simulate` like one `Reference`: step k uses
    ``steps[k]`` (mirrored on odd k, on the footprint ``offset(k)``). A walk is a start step, the
    periodic step N times and a stop step: the start step's swing sole lands at +stride, where
    step 1's stance sole is, and the stop step's lands beside its stance sole, so the footprints
    are those of the periodic gait, (k * stride, -width on odd k).

    ``before`` and ``after`` are optional double-support phases (`double_support`, their own
    durations) walked before the first step, on its footprints and in its frame, and after the
    last, on its footprints and in its (mirrored) frame: the weight shifts of a stand-to-stand
    walk.
    """

    steps: tuple[Reference, ...]
    before: Reference | None = None
    after: Reference | None = None

    def __post_init__(self):
        first = self.steps[0]
        for r in self.steps[1:]:
            if (r.step_time, r.stride, r.width) != (first.step_time, first.stride, first.width):
                raise ValueError("every step of a sequence needs the same step time and gait")

    def __getattr__(self, name):  # t, qpos, qvel, tau, com, ...: the first step's
        if name in ("steps", "before", "after"):  # not yet set (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.steps[0], name)

    def offset(self, step: int) -> np.ndarray:
        return self.steps[0].offset(step)

    def at(self, robot: Robot, step: int, s: float, anchor=None) -> dict[str, np.ndarray]:
        return self.steps[min(step, len(self.steps) - 1)].at(robot, step, s, anchor)


def _orthonormal(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    return u @ vt


def sole_site(side: str) -> str:
    """The name of the sole-point site `sim_spec` gives every model: the spec's sole point,
    whether the spec names a site or a body and offset."""
    return f"jaxwalk_{side}_sole"


def _site_of(m: mujoco.MjModel, side: str) -> int:
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, sole_site(side))


# --- the simulated robot ----------------------------------------------------------------------

SOLE_THICKNESS = 0.005  # m, half height of a sole box added where a foot has no geom


def sim_spec(robot: Robot) -> tuple[mujoco.MjSpec, list[str]]:
    """The robot's MJCF made into a model `simulate` can walk, whatever the file ships.

    Robot files are written for other controllers and scenes (MuJoCo Menagerie's give every geom
    contype 0 and list contact pairs in a scene file, drive the joints with position servos, and
    keep collision geoms in hidden groups), so the walk would fall without a word. Here:

    - the actuators are replaced by one torque motor per leg joint (gear 1, no control or force
      range: the controller clips its torques to the spec's limits), and the joints' actuator
      force ranges are lifted, so MuJoCo never clamps the servo's damping part, which is joint
      damping added back through the motor (`simulate`);
    - only the feet touch the floor: the geoms of the sole bodies collide, every other geom
      does not (no self-collision: the plan keeps knees and ankles apart, eq. 10), and a foot
      without a geom gets a massless box over the spec's sole rectangle (a prism over its sole
      polygon); contact pairs and excludes go;
    - every joint that is not a leg joint (or the free joint) is held at its nominal angle
      (the spec's ``[locked]`` table) by a joint equality constraint;
    - each sole point gets a site (`sole_site`), every geom a visible group, and keyframes and
      sensors (which name the old actuators) go.

    Body, joint and dof numbering is the MJCF's, so qpos and qvel of a plan apply unchanged.
    Returns (the spec, one line per change made, for ``jaxwalk check``).
    """
    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    m0 = robot.mj_model
    notes = []
    for kind, items in (("actuator", spec.actuators), ("sensor", spec.sensors),
                        ("keyframe", spec.keys), ("contact pair", spec.pairs),
                        ("contact exclude", spec.excludes)):  # fmt: skip
        items = list(items)
        if items:
            notes.append(f"{len(items)} {kind}(s) removed")
        for item in items:
            spec.delete(item)
    leg = set(robot.leg_joints)
    for name in robot.leg_joints:
        j = spec.joint(name)
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a = spec.add_actuator()
        a.name = f"jaxwalk_motor_{name}"
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.target = name
        a.set_to_motor()
        a.ctrllimited = a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    notes.append("12 torque motors on the leg joints, joint actuator force ranges lifted")
    locked = 0
    for j in spec.joints:
        if j.name in leg or j.type == mujoco.mjtJoint.mjJNT_FREE:
            continue
        jid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        if j.type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE) or jid < 0:
            from jaxwalk.robot import RobotError

            raise RobotError(
                f"{robot.spec_path}: joint '{j.name or '(unnamed)'}' is not a leg joint and "
                "cannot be held for the simulation (only named hinge and slide joints can)"
            )
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
        eq.name1 = j.name
        eq.data[:5] = [robot.locked_qpos[m0.jnt_qposadr[jid]], 0.0, 0.0, 0.0, 0.0]
        locked += 1
    if locked:
        notes.append(f"{locked} locked joint(s) held at their nominal angles")
    feet = {int(robot.sole[side].body): side for side in ("left", "right")}
    foot_geoms = {side: 0 for side in feet.values()}
    for g in spec.geoms:
        bid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, g.parent.name)
        on_foot = bid in feet and g.type != mujoco.mjtGeom.mjGEOM_PLANE
        g.contype = g.conaffinity = int(on_foot)
        if on_foot:
            foot_geoms[feet[bid]] += 1
        g.group = min(g.group, 2)  # groups 3-5 are hidden by default
    rear, front, hw = robot.sole_rect
    for side in ("left", "right"):
        pt = robot.sole[side]
        body = spec.body(mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, pt.body))
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.asarray(pt.rot, float).reshape(9))
        site = body.add_site()
        site.name, site.pos, site.quat = sole_site(side), pt.offset, quat
        if not foot_geoms[side]:
            box = body.add_geom()
            box.name = f"jaxwalk_{side}_sole_box"
            if robot.sole_polygon is None:
                box.type = mujoco.mjtGeom.mjGEOM_BOX
                box.size = [(rear + front) / 2, hw, SOLE_THICKNESS]
                box.pos = pt.offset + pt.rot @ np.array([(front - rear) / 2, 0.0, -SOLE_THICKNESS])
                what = "a sole box over the spec's rectangle"
            else:  # a prism over the polygon, its bottom face on the sole plane
                mesh = spec.add_mesh()
                mesh.name = f"jaxwalk_{side}_sole_prism"
                v = robot.sole_polygon
                z = np.zeros(len(v))
                mesh.uservert = np.concatenate(
                    [np.c_[v, z], np.c_[v, z - 2 * SOLE_THICKNESS]]
                ).ravel()
                box.type, box.meshname, box.pos = mujoco.mjtGeom.mjGEOM_MESH, mesh.name, pt.offset
                what = "a sole prism over the spec's polygon"
            box.quat = quat
            box.mass = 0.0
            box.contype = box.conaffinity = 1
            box.rgba = [0.3, 0.3, 0.35, 1.0]
            notes.append(f"{side} foot has no geom: {what} added")
        else:
            notes.append(f"{side} foot: {foot_geoms[side]} geom(s) of its body touch the floor")
    return spec, notes


@functools.cache
def control_model(robot: Robot) -> mujoco.MjModel:
    """The controller's nominal model (and the reference's): `sim_spec` without model errors,
    so that it has the sole sites whatever the spec names."""
    return sim_spec(robot)[0].compile()


def sim_model(robot: Robot, errors: ModelErrors, rng: np.random.Generator):
    """The simulation model: `sim_spec` plus a floor, perturbed by ``errors``.

    Returns:
        (mujoco.MjModel, {"mass_factor": (nbody,), "inertia_factor": (nbody,)}).
    """
    spec, _ = sim_spec(robot)
    floor = spec.worldbody.add_geom()
    floor.name = "jaxwalk_floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0.0, 0.0, 0.05]
    floor.contype = 1
    floor.conaffinity = 1
    floor.friction = [1.0, 0.005, 0.0001]
    floor.rgba = [0.85, 0.85, 0.8, 1.0]
    floor.solref = [0.005, 1.0]
    nb = len(spec.bodies)
    mass_f = np.ones(nb)
    inertia_f = np.ones(nb)
    if errors.mass:
        mass_f[1:] = 1.0 + rng.uniform(-errors.mass, errors.mass, nb - 1)
    if errors.inertia:
        inertia_f[1:] = 1.0 + rng.uniform(-errors.inertia, errors.inertia, nb - 1)
    m = spec.compile()
    # Scaled on the compiled model, then mj_setConst: derived constants such as the subtree
    # masses (which the COM computation divides by) must follow the new masses.
    m.body_mass[:] = m.body_mass * mass_f
    m.body_inertia[:] = m.body_inertia * inertia_f[:, None]
    mujoco.mj_setConst(m, mujoco.MjData(m))
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return m, {"mass_factor": mass_f, "inertia_factor": inertia_f}


def _actuator_of_dof(robot: Robot, m: mujoco.MjModel) -> np.ndarray:
    """Actuator index driving each leg joint, in leg order (motor actuators on the joints)."""
    out = np.full(12, -1)
    for a in range(m.nu):
        j = m.actuator_trnid[a, 0]
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            dof = m.jnt_dofadr[j]
            hit = np.flatnonzero(robot.leg_dofs == dof)
            if hit.size:
                out[hit[0]] = a
    return out


def positive_work(tau: np.ndarray, qvel: np.ndarray, dt: float | np.ndarray) -> float:
    """Eq. 5 on sampled torques and velocities: sum over joints of the integral of
    max(qvel * tau, 0), by the rectangle rule (samples held for ``dt``).

    Args:
        tau: (T, n) N m. qvel: (T, n) rad/s. dt: s, a scalar or (T,) per-sample durations.

    Returns:
        Positive work, J.
    """
    p = np.maximum(np.asarray(tau) * np.asarray(qvel), 0.0).sum(-1)
    return float(np.sum(p * dt))


def _foot_wrench(m, d, geom_ids: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """Total contact force (3,) and moment about the world origin (3,) on a set of geoms."""
    f6 = np.zeros(6)
    force = np.zeros(3)
    moment = np.zeros(3)
    for i in range(d.ncon):
        c = d.contact[i]
        if c.geom1 in geom_ids or c.geom2 in geom_ids:
            mujoco.mj_contactForce(m, d, i, f6)
            frame = c.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2
            f = frame.T @ f6[:3]  # on geom2, from geom1
            if c.geom1 in geom_ids:
                f = -f
            force += f
            moment += np.cross(c.pos, f)
    return force, moment


@dataclasses.dataclass
class SimResult:
    """One execution.

    Attributes:
        fell: whether the robot fell; fell_time: when, s (None if it did not).
        steps_completed: whole steps walked before the end or the fall.
        cost_per_step: (steps_completed,) executed positive work per step, J (link torques).
        motor_cost_per_step: the same for the motor torques and speeds (elastic joints only).
        arrays: recorded time series (time, qpos, qvel, tau, zmp, zmp_ref, com, com_ref, com_cmd).
        zmp_rms, zmp_max: ZMP tracking error over the walk, m. com_rms: COM error, m.
        advance: pelvis x travelled per completed step, m. placement_error: largest distance
            of a landed stance sole from its planned footprint, m.
        factors: the sampled model-error factors.
        settle_cost: positive work while settling after the last step (`SimSettings.settle`), J.
        before_cost, after_cost: positive work of the double-support phases of a
            `StepSequence` (None where it has none, or where the walk did not get there), J.
    """

    fell: bool
    fell_time: float | None
    steps_completed: int
    cost_per_step: list
    motor_cost_per_step: list
    arrays: dict
    zmp_rms: float
    zmp_max: float
    com_rms: float
    advance: float | None
    placement_error: float | None
    factors: dict
    settle_cost: float = 0.0
    before_cost: float | None = None
    after_cost: float | None = None


def _measured_zmp(m, d, robot: Robot, sole_geoms, site, e: ModelErrors, rng, airborne):
    """The ZMP (3,) from the contact forces on both soles, as the foot sensors see them (with
    ``e``'s noise); ``airborne`` where the feet carry (almost) nothing: no feedback then."""
    force = np.zeros(3)
    moment = np.zeros(3)
    for side in ("left", "right"):
        f, mo = _foot_wrench(m, d, sole_geoms[side])
        if (e.force_noise or e.torque_noise) and f[2] > 1.0:
            sp = d.site_xpos[site[side]]
            df = rng.normal(0.0, e.force_noise, 3)
            dm = rng.normal(0.0, e.torque_noise, 3)
            f = f + df
            mo = mo + np.cross(sp, df) + dm
        force += f
        moment += mo
    if force[2] > 1e-3 * robot.mass * G:
        return np.array([-moment[1] / force[2], moment[0] / force[2], 0.0])
    return airborne.copy()


class _Clik:
    """Closed-loop inverse kinematics on the nominal model (the controller's own model of the
    robot, integrated from its own commands): stance sole held on its footprint, the swing
    sole's pose and twist, the commanded COM and the pelvis orientation, least squares over the
    free-flyer and leg dofs (locked joints stay put)."""

    def __init__(self, robot: Robot, qpos0: np.ndarray, site: dict, gain: float):
        self.robot, self.site, self.gain = robot, site, gain
        self.model = control_model(robot)
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = qpos0
        self.cols = np.concatenate([np.arange(6), robot.leg_dofs])
        nv = self.model.nv
        self.jp, self.jr, self.jc = np.zeros((3, nv)), np.zeros((3, nv)), np.zeros((3, nv))

    def shift(self, delta: np.ndarray) -> None:
        """Move the model horizontally by ``delta`` (2,): a new footprint, nothing jumps."""
        self.data.qpos[:2] += delta

    def step(self, stance, swing, anchor, r, xc, xc_dot, dt):
        """One tick: joint references (q_d, qd_d), leg order."""
        m, kin, g = self.model, self.data, self.gain
        jp, jr, jc, cols, body = self.jp, self.jr, self.jc, self.cols, self.robot.root_body
        mujoco.mj_kinematics(m, kin)
        mujoco.mj_comPos(m, kin)
        rows, rhs = [], []
        for side, pos_d, rot_d, vel_d in (
            (stance, anchor, np.eye(3), np.zeros(6)),
            (swing, r["swing_pos"], r["swing_rot"], r["swing_vel"]),
        ):
            sid = self.site[side]
            mujoco.mj_jacSite(m, kin, jp, jr, sid)
            rot = kin.site_xmat[sid].reshape(3, 3)
            rows += [jp[:, cols].copy(), jr[:, cols].copy()]
            rhs += [
                vel_d[:3] + g * (pos_d - kin.site_xpos[sid]),
                vel_d[3:] + g * _rot_err(rot_d, rot),
            ]
        mujoco.mj_jacSubtreeCom(m, kin, jc, body)
        rows.append(jc[:, cols].copy())
        rhs.append(xc_dot + g * (xc - kin.subtree_com[body]))
        mujoco.mj_jacBody(m, kin, jp, jr, body)
        rows.append(jr[:, cols].copy())
        rhs.append(r["pelvis_omega"] + g * _rot_err(r["pelvis_rot"], kin.xmat[body].reshape(3, 3)))
        jac = np.vstack(rows)
        v = np.concatenate(rhs)
        qdot = np.linalg.solve(jac.T @ jac + 1e-8 * np.eye(len(cols)), jac.T @ v)
        full = np.zeros(m.nv)
        full[cols] = qdot
        mujoco.mj_integratePos(m, kin.qpos, full, dt)
        return kin.qpos[self.robot.leg_qpos].copy(), qdot[6:]


class _ElasticDrive:
    """A motor on a spring per leg joint, B th'' = tau_m - K (th - q) - D (th' - qd), with the
    servo tau_m = tau_ff + Kp (th_d - th) + Kd (qd_d - th') on the motor and the usual
    spring-deflection feed-forward th_d = q_d + tau_ff / K; implicit Euler in the motor state
    (the link state held), so a stiff spring and servo stay stable."""

    def __init__(self, e: ModelErrors, g: Gains, inertia, theta, theta_dot, lo, hi):
        self.e, self.g, self.inertia, self.lo, self.hi = e, g, inertia, lo, hi
        self.theta, self.theta_dot = theta, theta_dot

    def step(self, tau_ff, q_d, qd_d, q, qd, dt):
        """(ctrl of the joint actuators, torque the link feels, motor torque) for this tick."""
        e, g = self.e, self.g
        kj, dj = e.joint_stiffness, e.joint_damping
        th_d = q_d + tau_ff / kj
        free = tau_ff + g.servo_kp * (th_d - self.theta) + g.servo_kd * qd_d
        free = free - kj * (self.theta - q) + dj * qd
        stiff = dt * (g.servo_kp + kj) + g.servo_kd + dj
        self.theta_dot = (self.inertia * self.theta_dot + dt * free) / (self.inertia + dt * stiff)
        self.theta = self.theta + dt * self.theta_dot
        tau_m = tau_ff + g.servo_kp * (th_d - self.theta) + g.servo_kd * (qd_d - self.theta_dot)
        tau_m = np.clip(tau_m, self.lo, self.hi)
        ctrl = kj * (self.theta - q) + dj * self.theta_dot  # -dj * qd is joint damping
        applied = kj * (self.theta - q) + dj * (self.theta_dot - qd)  # what the link feels
        return ctrl, applied, tau_m


def simulate(robot: Robot, ref: Reference, settings: SimSettings = SimSettings()) -> SimResult:
    """Walk ``settings.steps`` steps of the plan ``ref`` in closed loop (module docstring)."""
    return _ClosedLoop(robot, ref, settings).run()


class _ClosedLoop:
    """One execution of `simulate`, tick by tick: the simulated robot (`sim_model`, its servos
    or elastic drives), the phase schedule (double support before, the steps, double support
    after, settling), the stabiliser's state (commanded COM, CLIK, the footprint it stands
    on) and what is recorded."""

    def __init__(self, robot: Robot, ref: Reference, settings: SimSettings):
        self.robot, self.ref, self.settings = robot, ref, settings
        self.rng = np.random.default_rng(settings.seed)
        g, e = settings.gains, settings.errors
        m, self.factors = sim_model(robot, e, self.rng)
        self.dt = dt = settings.timestep
        m.opt.timestep = dt
        self.m, self.d = m, mujoco.MjData(m)
        legv = robot.leg_dofs
        self.act = _actuator_of_dof(robot, m)  # sim_spec's motors, in leg order
        self.lo, self.hi = robot.torque_limit[:, 0], robot.torque_limit[:, 1]
        self.sole_geoms = {s: _geoms_of(m, robot.sole[s].body) for s in ("left", "right")}
        self.site = {side: _site_of(m, side) for side in ("left", "right")}

        elastic = e.joint_stiffness > 0
        armature = m.dof_armature[legv].copy()
        if elastic:
            m.dof_armature[legv] = 0.1 * armature  # the rotor sits on the motor side of the spring
            m.dof_damping[legv] = e.joint_damping
        else:
            m.dof_damping[legv] = g.servo_kd  # implicit in implicitfast: stiff gains stay stable

        # Double-support phases before the first step and after the last (a StepSequence's).
        self.before, self.after = getattr(ref, "before", None), getattr(ref, "after", None)
        self.n_before = int(round(self.before.step_time / dt)) if self.before is not None else 0
        n_after = int(round(self.after.step_time / dt)) if self.after is not None else 0
        first = self.before if self.before is not None else ref
        self.ticks_per_step = int(round(ref.step_time / dt))
        self.n_walk = self.n_before + settings.steps * self.ticks_per_step  # to the last step's end
        self.n_after_end = self.n_walk + n_after
        self.n_ticks = self.n_after_end + int(round(settings.settle / dt))

        # Start on the plan's own initial state.
        d = self.d
        d.qpos[:] = first.qpos[0]
        d.qvel[:] = first.qvel[0]
        mujoco.mj_forward(m, d)
        self.clik = _Clik(robot, first.qpos[0], self.site, g.clik)
        self.drive = None
        if elastic:
            theta = d.qpos[robot.leg_qpos].copy() + first.tau[0] / e.joint_stiffness
            self.drive = _ElasticDrive(
                e, g, 0.9 * armature, theta, d.qvel[legv].copy(), self.lo, self.hi
            )
        self.z0 = d.xpos[robot.root_body, 2]
        self.x0 = d.xpos[robot.root_body, 0]
        self.xc = first.com[0].copy()  # the commanded COM (eq. 20)
        self.push = np.array([*e.push, 0.0])
        self.anchor = ref.offset(0)  # the stance footprint the controller stands on
        self.prev_zmp_end = None  # the last step's final ZMP, blended into the next step's
        self.placement = []

        self.rec = {
            k: []
            for k in ("time", "qpos", "qvel", "tau", "zmp", "zmp_ref", "com", "com_ref", "com_cmd")
        }
        self.work = np.zeros(settings.steps)
        self.motor_work = np.zeros(settings.steps)
        self.phase_work = {"before": 0.0, "after": 0.0, "settle": 0.0}
        self.zmp_err, self.com_err = [], []

    def run(self) -> SimResult:
        fell_time = None
        for n in range(self.n_ticks):
            self.tick(n)
            mujoco.mj_step(self.m, self.d)
            if self.fallen():
                fell_time = (n + 1) * self.dt
                break
        return self.result(n, fell_time)

    def schedule(self, n: int):
        """(phase, plan, step k, time s in the phase) of tick n."""
        dt, steps = self.dt, self.settings.steps
        if n < self.n_before:  # both feet down, on the first step's footprints
            return "before", self.before, 0, n * dt
        if n < self.n_walk:
            k, s = divmod(n - self.n_before, self.ticks_per_step)
            return "step", self.ref, k, s * dt
        if n < self.n_after_end:  # both feet down, on the last step's footprints
            return "after", self.after, steps - 1, (n - self.n_walk) * dt
        plan = self.after if self.after is not None else self.ref  # settling: held
        return "settle", plan, steps - 1, plan.step_time

    def land(self, k: int, stance: str) -> None:
        """Support change into step k: the new step is planned from where the foot really
        landed; the controller's model and the commanded COM move with it, so nothing jumps."""
        ref = self.ref
        expected = self.anchor + ref.offset(k) - ref.offset(k - 1)
        if self.settings.gains.footstep_correction:  # the swing sole was steered onto it
            expected = ref.offset(k)
        landed = np.array([*self.d.site_xpos[self.site[stance]][:2], 0.0])
        self.placement.append(float(np.linalg.norm(landed[:2] - expected[:2])))
        delta = landed - expected
        self.clik.shift(delta[:2])
        self.xc[:2] += delta[:2]
        self.prev_zmp_end = ref.at(self.robot, k - 1, ref.step_time, self.anchor)["zmp"] + delta
        self.anchor = landed

    def tick(self, n: int) -> None:
        """The controller's tick n: references, eq. 20, CLIK, joint torques, work, record."""
        robot, ref, g, e = self.robot, self.ref, self.settings.gains, self.settings.errors
        m, d, dt = self.m, self.d, self.dt
        t = n * dt
        phase, plan, k, s = self.schedule(n)
        stance, swing = ("left", "right") if k % 2 == 0 else ("right", "left")
        if phase == "step" and s == 0.0 and k > 0:
            self.land(k, stance)
        r = plan.at(robot, k, s, self.anchor)
        if g.footstep_correction:  # after the last step: its final correction, held
            u = s / ref.step_time if phase == "step" else float(phase != "before")
            _toward_footprint(r, self.anchor - ref.offset(k), u, ref.step_time)
        p_d = r["zmp"]
        if phase == "step" and self.prev_zmp_end is not None and s < g.zmp_blend:
            a = s / g.zmp_blend
            p_d = (1.0 - a) * self.prev_zmp_end + a * p_d
        p = _measured_zmp(m, d, robot, self.sole_geoms, self.site, e, self.rng, airborne=p_d)
        com = d.subtree_com[robot.root_body].copy()

        # Eq. 20 on the horizontal COM.
        xc, xc_dot = self.xc, r["com_vel"].copy()
        if g.balance:
            xc_dot[:2] += -g.k_p * (p_d[:2] - p[:2]) + g.k_c * (r["com"][:2] - com[:2])
        xc[:2] += dt * xc_dot[:2]
        xc[2] = r["com"][2]
        q_d, qd_d = self.clik.step(stance, swing, self.anchor, r, xc, xc_dot, dt)

        # Joint servos with the planned torques as feed-forward.
        q, qd = d.qpos[robot.leg_qpos], d.qvel[robot.leg_dofs]
        if self.drive is not None:
            d.ctrl[self.act], applied, tau_m = self.drive.step(r["tau"], q_d, qd_d, q, qd, dt)
            self.motor_work[k] += positive_work(tau_m[None], self.drive.theta_dot[None], dt)
        else:
            want = r["tau"] + g.servo_kp * (q_d - q) + g.servo_kd * (qd_d - qd)
            want = np.clip(want, self.lo, self.hi)
            d.ctrl[self.act] = want + g.servo_kd * qd  # joint damping adds -kd * qd
            applied = want
        w = positive_work(applied[None], qd[None], dt)
        if phase == "step":
            self.work[k] += w
        else:
            self.phase_work[phase] += w
        if e.push[0] or e.push[1]:
            on = e.push_time <= t < e.push_time + e.push_duration
            d.xfrc_applied[robot.root_body, :3] = self.push if on else 0.0

        self.zmp_err.append(np.linalg.norm(p[:2] - p_d[:2]))
        self.com_err.append(np.linalg.norm(com[:2] - r["com"][:2]))
        if n % self.settings.record_every == 0:
            for key, val in (
                ("time", t),
                ("qpos", d.qpos.copy()),
                ("qvel", d.qvel.copy()),
                ("tau", applied.copy()),
                ("zmp", p[:2].copy()),
                ("zmp_ref", p_d[:2].copy()),
                ("com", com),
                ("com_ref", r["com"].copy()),
                ("com_cmd", xc.copy()),
            ):
                self.rec[key].append(val)

    def fallen(self) -> bool:
        d, root, st = self.d, self.robot.root_body, self.settings
        up = d.xmat[root].reshape(3, 3)[2, 2]
        return (
            not np.all(np.isfinite(d.qpos))
            or d.xpos[root, 2] < st.fall_height * self.z0
            or math.acos(min(1.0, max(-1.0, up))) > st.fall_tilt
        )

    def result(self, n: int, fell_time: float | None) -> SimResult:
        """The SimResult of a walk that ended after tick n (fell at fell_time, or None)."""
        d, root, dt, ref = self.d, self.robot.root_body, self.dt, self.ref
        walked = (n + 1) * dt if fell_time is None else fell_time  # s, the phases before too
        done = min(
            max(0, int((walked - self.n_before * dt) / ref.step_time + 1e-9)), self.settings.steps
        )
        done_before = walked >= self.n_before * dt
        ended_after = fell_time is None or fell_time >= self.n_after_end * dt
        adv = (
            float((d.xpos[root, 0] - self.x0) / done)
            if done and np.isfinite(d.xpos[root, 0])
            else None
        )
        zmp_err, com_err, placement = self.zmp_err, self.com_err, self.placement[:done]
        return SimResult(
            fell=fell_time is not None,
            fell_time=fell_time,
            steps_completed=int(done),
            cost_per_step=[float(w) for w in self.work[:done]],
            motor_cost_per_step=(
                [float(w) for w in self.motor_work[:done]] if self.drive is not None else []
            ),
            arrays={k: np.asarray(v, float) for k, v in self.rec.items()},
            zmp_rms=float(np.sqrt(np.mean(np.square(zmp_err)))) if zmp_err else float("nan"),
            zmp_max=float(np.max(zmp_err)) if zmp_err else float("nan"),
            com_rms=float(np.sqrt(np.mean(np.square(com_err)))) if com_err else float("nan"),
            advance=adv,
            placement_error=float(max(placement)) if placement else None,
            factors={k: v.tolist() for k, v in self.factors.items()},
            settle_cost=self.phase_work["settle"],
            before_cost=self.phase_work["before"]
            if self.before is not None and done_before
            else None,
            after_cost=self.phase_work["after"] if self.after is not None and ended_after else None,
        )


def _toward_footprint(r: dict, drift: np.ndarray, u: float, step_time: float) -> None:
    """Gains.footstep_correction on the references ``r`` of one tick, in place: ``drift`` (3,)
    is where the stance sole stands minus its planned footprint, ``u`` in [0, 1] how far into
    the step. The swing sole's reference moves by -drift and the COM's by -drift / 2 along the
    smoothstep 3 u^2 - 2 u^3 (zero rate at both ends), their velocities with its derivative."""
    b = u * u * (3.0 - 2.0 * u)
    b_dot = 6.0 * u * (1.0 - u) / step_time
    shift = np.array([drift[0], drift[1], 0.0])
    r["swing_pos"] = r["swing_pos"] - b * shift
    r["swing_vel"] = np.concatenate([r["swing_vel"][:3] - b_dot * shift, r["swing_vel"][3:]])
    r["com"] = r["com"] - 0.5 * b * shift
    r["com_vel"] = r["com_vel"] - 0.5 * b_dot * shift


def _rot_err(target: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """World rotation vector (small-angle) taking ``rot`` to ``target``."""
    e = target @ rot.T
    return 0.5 * np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])


def _geoms_of(m: mujoco.MjModel, body: int) -> set[int]:
    return {i for i in range(m.ngeom) if m.geom_bodyid[i] == body and m.geom_contype[i]}


def load_plan(case_dir: str | Path) -> tuple[dict, dict]:
    """best.npz and run.json of a case folder; FileNotFoundError naming the missing file."""
    from jaxwalk import io, records

    case_dir = Path(case_dir)
    if not case_dir.is_dir():
        raise io.MissingInput(f"{case_dir}: no such case folder")
    for name in ("run.json", "best.npz"):
        if not (case_dir / name).is_file():
            raise io.MissingInput(
                f"{case_dir}: missing {name} (run `jaxwalk sweep` for this case first)"
            )
    run = records.read_run(case_dir)
    return io.read_npz(case_dir / "best.npz", io.BEST_KEYS), run


# --- the commands: jaxwalk simulate / jaxwalk baseline ----------------------------------------

TRIAL_SEED = 1000  # trial i draws its model errors from seed TRIAL_SEED + i (same for baseline)


def _settings_record(steps: int, trials: int, errors: ModelErrors, gains: Gains) -> dict:
    """The ``settings`` of sim.json, baseline.json and walk.json."""
    return {
        "steps": steps,
        "timestep": SimSettings().timestep,
        "gains": dataclasses.asdict(gains),
        "trial_errors": dataclasses.asdict(errors),
        "trial_seeds": [TRIAL_SEED + i for i in range(trials)],
    }


def _summary(res: SimResult, planned: float) -> dict[str, Any]:
    cost = np.asarray(res.cost_per_step, float)
    return {
        "steps_completed": res.steps_completed,
        "fell": res.fell,
        "fell_time": res.fell_time,
        "executed_cost_per_step": res.cost_per_step,
        "executed_cost_mean": float(cost.mean()) if cost.size else None,
        "relative_cost_error": float(cost.mean() / planned - 1.0) if cost.size else None,
        "motor_cost_per_step": res.motor_cost_per_step,
        "zmp_tracking_error": {"rms": res.zmp_rms, "max": res.zmp_max, "unit": "m"},
        "com_tracking_error": {"rms": res.com_rms, "unit": "m"},
        "advance_per_step": res.advance,
        "placement_error_max": res.placement_error,
        "model_error_factors": res.factors,
    }


def execute(
    robot: Robot,
    plan: dict,
    stride: float,
    width: float,
    *,
    steps: int = 10,
    trials: int = 0,
    errors: ModelErrors = DEFAULT_ERRORS,
    gains: Gains = Gains(),
    log=print,
) -> tuple[dict[str, Any], SimResult]:
    """A nominal execution (no model errors) and ``trials`` perturbed ones of one plan.

    Returns:
        (the sim.json content without the file-level keys, the nominal SimResult).
    """
    import time

    ref = Reference.from_plan(robot, plan, stride, width)
    planned = float(plan["cost"])
    t0 = time.perf_counter()
    nominal = simulate(robot, ref, SimSettings(steps=steps, gains=gains))
    log(
        f"  nominal: {nominal.steps_completed}/{steps} steps"
        + (f", fell at {nominal.fell_time:.3f} s" if nominal.fell else "")
        + (
            f", {np.mean(nominal.cost_per_step):.2f} J/step executed vs {planned:.2f} J planned"
            if nominal.cost_per_step
            else ""
        )
    )
    out = {"planned_cost": planned, **_summary(nominal, planned)}
    rows = []
    for i in range(trials):
        r = simulate(
            robot,
            ref,
            SimSettings(steps=steps, gains=gains, errors=errors, seed=TRIAL_SEED + i),
        )
        rows.append({"seed": TRIAL_SEED + i, **_summary(r, planned)})
        log(
            f"  trial {i + 1}/{trials}: {r.steps_completed}/{steps} steps"
            + (f", fell at {r.fell_time:.3f} s" if r.fell else "")
            + (f", {np.mean(r.cost_per_step):.2f} J/step" if r.cost_per_step else "")
        )
    costs = [c for row in rows for c in row["executed_cost_per_step"]]
    out["trials"] = rows
    out["trials_summary"] = {
        "n": trials,
        "n_fell": int(sum(row["fell"] for row in rows)),
        "n_walked_all_steps": int(sum(row["steps_completed"] == steps for row in rows)),
        "cost_per_step_median": float(np.median(costs)) if costs else None,
        "cost_per_step_min": float(np.min(costs)) if costs else None,
        "cost_per_step_max": float(np.max(costs)) if costs else None,
        "relative_cost_error_median": float(np.median(costs) / planned - 1.0) if costs else None,
    }
    out["settings"] = _settings_record(steps, trials, errors, gains)
    out["wall_s"] = time.perf_counter() - t0
    return out, nominal


def _stop_state(res: SimResult, seq: StepSequence, robot: Robot) -> tuple[float, float]:
    """(COM speed at the end, m/s; horizontal distance of the final COM from the plan's, m)."""
    a = res.arrays
    com, t = a["com"], a["time"]
    speed = float(np.linalg.norm(com[-1] - com[-2]) / (t[-1] - t[-2]))
    k = len(seq.steps) - 1
    last = seq.after if seq.after is not None else seq.steps[-1]
    planned = last.at(robot, k, last.step_time)["com"]  # on the planned footprints
    return speed, float(np.linalg.norm(com[-1][:2] - planned[:2]))


def walk(
    robot: Robot,
    plans: dict[str, dict],
    stride: float,
    width: float,
    *,
    steps: int = 10,
    trials: int = 0,
    errors: ModelErrors = DEFAULT_ERRORS,
    gains: Gains = Gains(),
    settle: float = 1.0,
    weight_shifts: tuple | None = None,
    log=print,
) -> tuple[dict[str, Any], SimResult]:
    """Stand, start, ``steps`` periodic steps, stop, stand: executed like `execute` (nominal
    and ``trials`` perturbed walks). ``plans``: best.npz-like ``start``, ``periodic``, ``stop``.
    ``weight_shifts``: the double-support phases before the start step and after the stop
    step (`double_support.for_walk`), or None: the walk then starts and ends standing on the
    stance foot of the start and stop steps. After the last phase the controller holds its
    final references for ``settle`` s, and the final COM speed and stopping place are
    measured at the end of that.

    Returns:
        (walk.json's content without the file-level keys, the nominal SimResult).
    """
    import time

    refs = {k: Reference.from_plan(robot, plans[k], stride, width) for k in plans}
    shifts = [None, None]
    if weight_shifts is not None:
        shifts = [Reference.from_plan(robot, w.as_plan(), stride, width) for w in weight_shifts]
    seq = StepSequence(
        (refs["start"],) + (refs["periodic"],) * steps + (refs["stop"],), *shifts
    )  # fmt: skip
    kinds = ["start"] + ["periodic"] * steps + ["stop"]
    n = len(kinds)
    tf = seq.step_time
    t_before = shifts[0].step_time if shifts[0] is not None else 0.0
    t0 = time.perf_counter()

    def one(settings):
        res = simulate(robot, seq, settings)
        done = res.steps_completed == n and not res.fell  # the settling included
        speed, place = _stop_state(res, seq, robot) if done else (None, None)
        phases = [
            {
                "kind": kind,
                "start_s": t_before + i * tf,
                "end_s": t_before + (i + 1) * tf,
                "planned_cost": float(plans[kind]["cost"]),
                "executed_cost": res.cost_per_step[i] if i < len(res.cost_per_step) else None,
            }
            for i, kind in enumerate(kinds)
        ]
        if weight_shifts is not None:
            t_end = t_before + n * tf
            before, after = weight_shifts
            phases.insert(0, {
                "kind": "weight_shift", "start_s": 0.0, "end_s": t_before,
                "planned_cost": before.cost, "executed_cost": res.before_cost,
            })  # fmt: skip
            phases.append({
                "kind": "weight_shift", "start_s": t_end, "end_s": t_end + after.t[-1],
                "planned_cost": after.cost, "executed_cost": res.after_cost,
            })  # fmt: skip
        return res, {
            "fell": res.fell,
            "fell_time": res.fell_time,
            "steps_completed": res.steps_completed,
            "periodic_steps_completed": max(0, min(res.steps_completed - 1, steps)),
            "phases": phases,
            "final_com_speed": speed,
            "stop_position_error": place,
            "weight_shift_s": t_before,
            "settle_s": settle,
            "settle_cost": res.settle_cost,
            "zmp_tracking_error": {"rms": res.zmp_rms, "max": res.zmp_max, "unit": "m"},
            "placement_error_max": res.placement_error,
            "model_error_factors": res.factors,
        }

    nominal, out = one(SimSettings(steps=n, gains=gains, settle=settle))
    log(
        f"  nominal: {nominal.steps_completed}/{n} steps (start, {steps} periodic, stop)"
        + (f", fell at {nominal.fell_time:.3f} s" if nominal.fell else "")
        + (
            f", ends at {out['final_com_speed']:.4f} m/s, {out['stop_position_error']:.4f} m "
            "from the planned stop"
            if out["final_com_speed"] is not None
            else ""
        )
    )
    rows = []
    for i in range(trials):
        _, row = one(
            SimSettings(steps=n, gains=gains, errors=errors, seed=TRIAL_SEED + i, settle=settle)
        )
        rows.append({"seed": TRIAL_SEED + i, **row})
        log(
            f"  trial {i + 1}/{trials}: {row['steps_completed']}/{n} steps"
            + (f", fell at {row['fell_time']:.3f} s" if row["fell"] else "")
            + (
                f", {row['stop_position_error']:.4f} m from the planned stop"
                if row["stop_position_error"] is not None
                else ""
            )
        )
    out["trials"] = rows
    ok = [r for r in rows if r["steps_completed"] == n and not r["fell"]]
    out["trials_summary"] = {
        "n": trials,
        "n_fell": int(sum(r["fell"] for r in rows)),
        "n_walked_all_steps": len(ok),
        "stop_position_error_max": max((r["stop_position_error"] for r in ok), default=None),
        "final_com_speed_max": max((r["final_com_speed"] for r in ok), default=None),
    }
    out["settings"] = _settings_record(steps, trials, errors, gains)
    out["wall_s"] = time.perf_counter() - t0
    return out, nominal


def _render_model(robot: Robot) -> mujoco.MjModel:
    """`sim_spec` on a checkered floor of 0.25 m squares, so that the motion shows when the
    camera moves with the robot (rendering only; the simulation's floor is `sim_model`'s)."""
    spec, _ = sim_spec(robot)
    spec.add_texture(
        name="jaxwalk_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=64, height=64,
        rgb1=[0.86, 0.86, 0.82], rgb2=[0.70, 0.72, 0.70],
    )  # fmt: skip
    material = spec.add_material(name="jaxwalk_checker", texrepeat=[2.0, 2.0])
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "jaxwalk_checker"
    floor = spec.worldbody.add_geom()
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0.0, 0.0, 0.05]
    floor.material = "jaxwalk_checker"
    floor.contype = floor.conaffinity = 0
    if not spec.lights:  # Menagerie keeps its lights in the scene file: light it from above
        light = spec.worldbody.add_light()
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.pos, light.dir = [0.0, 0.0, 3.0], [0.0, 0.0, -1.0]
    return spec.compile()


def _render_frames(
    robot: Robot, qpos: np.ndarray, pick: np.ndarray, *, follow: bool, size=(360, 260)
) -> list[np.ndarray]:
    """RGB images of the robot at the states qpos[pick], seen from the side by MuJoCo's
    offscreen renderer; the camera stays put at the middle frame, or moves with the pelvis
    (`follow`). Raises RuntimeError with the reason where there is no offscreen GL."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    m = _render_model(robot)
    d = mujoco.MjData(m)
    try:
        renderer = mujoco.Renderer(m, size[1], size[0])
    except Exception as e:  # no display and no offscreen GL
        raise RuntimeError(
            f"offscreen rendering is not available ({e!r}); set MUJOCO_GL=egl"
        ) from e
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    images = []
    try:
        d.qpos[:] = qpos[pick[len(pick) // 2]]
        mujoco.mj_forward(m, d)
        # Framed for the robot's size: biped12's pelvis at 0.88 m gives distance 2.6 m.
        size = max(float(d.xpos[robot.root_body, 2]), 0.1)
        cam.distance, cam.azimuth, cam.elevation = 2.95 * size, 100.0, -8.0
        aim = 0.57 * size
        cam.lookat[:] = [d.qpos[0], d.qpos[1], aim]
        for i in pick:
            d.qpos[:] = qpos[i]
            mujoco.mj_forward(m, d)
            if follow:
                cam.lookat[:] = [d.qpos[0], d.qpos[1], aim]
            renderer.update_scene(d, camera=cam)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    return images


def render_filmstrip(
    robot: Robot,
    qpos: np.ndarray,
    times: np.ndarray,
    path,
    *,
    frames: int = 8,
    window: float = 1.6,
    title: str = "closed-loop execution in MuJoCo (Fig. 1)",
    follow: bool = False,
):
    """A filmstrip of the walking robot (Fig. 1) by MuJoCo's offscreen renderer: `frames`
    pictures out of the `window` s in the middle of the walk, the camera fixed there or moving
    with the pelvis (`follow`, for a long walk).

    Needs an offscreen OpenGL (``MUJOCO_GL=egl`` with libegl1 and libgl1 on Linux); raises
    RuntimeError with the reason when there is none.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxwalk import io

    times = np.asarray(times)
    t_mid = times[-1] / 2.0
    span = (times >= t_mid - window / 2) & (times <= t_mid + window / 2)
    idx = np.flatnonzero(span) if span.any() else np.arange(len(times))
    pick = idx[np.linspace(0, len(idx) - 1, frames).round().astype(int)]
    images = _render_frames(robot, qpos, pick, follow=follow)
    fig, axes = plt.subplots(1, frames, figsize=(1.7 * frames, 2.6))
    for ax, img, i in zip(np.atleast_1d(axes), images, pick):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"t = {times[i]:.2f} s", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    io.save_figure(fig, path)
    plt.close(fig)
    return Path(path)


def render_video(
    robot: Robot, qpos: np.ndarray, times: np.ndarray, path, *, fps: float = 15.0,
    size=(320, 240),
):  # fmt: skip
    """The whole of a walk as an animated GIF a person can watch, in real time at `fps`
    frames per second, the camera moving with the pelvis; the clock is drawn into each frame.
    Written in one go (write, then rename). Needs offscreen GL like `render_filmstrip`."""
    import io as _bytes_io

    from PIL import Image, ImageDraw

    from jaxwalk import io

    times = np.asarray(times, float)
    if len(times) == 0:
        raise RuntimeError("nothing to render: the walk has no samples")
    frame_times = np.arange(times[0], times[-1] + 1e-9, 1.0 / fps)
    pick = np.clip(np.searchsorted(times, frame_times), 0, len(times) - 1)
    images = []
    for img, t in zip(_render_frames(robot, qpos, pick, follow=True, size=size), frame_times):
        frame = Image.fromarray(img)
        ImageDraw.Draw(frame).text((6, 4), f"t = {t:5.2f} s", fill=(255, 255, 255))
        images.append(frame.quantize(colors=128, method=Image.Quantize.MEDIANCUT))
    buf = _bytes_io.BytesIO()
    images[0].save(
        buf, format="GIF", save_all=True, append_images=images[1:],
        duration=round(1000.0 / fps), loop=0, optimize=True,
    )  # fmt: skip
    return io.write_bytes(path, buf.getvalue())
