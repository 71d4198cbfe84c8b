"""Robot loading: a floating-base biped MJCF plus its robot spec (robot.toml).

Names become index arrays here, once; nothing inside jit looks a name up. The robot spec format
is described in assets/README.md and docs/robot.md.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import tomllib
from pathlib import Path

import mujoco
import numpy as np

from jaxwalk.io import InputError

REPO = Path(__file__).resolve().parent.parent
ASSETS = REPO / "assets"
SIDES = ("left", "right")


class RobotError(InputError):
    """A robot spec or MJCF that cannot be used; the message names the file and the item."""


@dataclasses.dataclass(frozen=True, eq=False)
class Point:
    """A point fixed on a body: `offset` (3,) m in the body frame, `rot` (3, 3) frame axes."""

    body: int
    offset: np.ndarray
    rot: np.ndarray
    name: str


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A loaded biped. Hashable by identity, so it can be a static argument of jit (and
    `load_robot` gives the same one for an unchanged spec, so programs are shared).

    Leg arrays are in `leg_joints` order: left leg hip to foot, then right leg hip to foot.

    Attributes:
      name: robot name (folder under assets/ or the spec's stem).
      spec_path: the robot.toml it came from.
      mjcf_path: the MJCF file.
      mj_model: the MuJoCo model (contacts are irrelevant: the optimisation never collides).
      mjx_model: the same model on MJX.
      leg_joints: 12 joint names.
      leg_qpos, leg_dofs: (12,) int, qpos and dof address of each leg joint.
      mirror_index: (12,) int, the mirror partner of each leg joint (left i <-> right i).
      mirror_sign: (12,) +-1, sign flip under left/right mirroring (eq. 19).
      angle_limit: (12, 2) rad. speed_limit: (12,) rad/s. torque_limit: (12, 2) N m.
      sole: {"left": Point, "right": Point}, the sole point and frame of each foot.
      sole_rect: (rear, front, half_width) m, the sole rectangle relative to the sole point
        (the bounding box of the sole polygon where the spec gives one): the footprints of the
        virtual floor, the capture-point ZMP, the report's outlines.
      sole_polygon: (V, 2) m, the spec's sole polygon (convex hull, counter-clockwise) in the
        sole frame, or None where the spec gives the rectangle.
      collision: {"left_knee", "right_knee", "left_ankle", "right_ankle"} -> Point.
      locked_qpos: (nq,) nominal whole-model qpos for joints that are not leg joints.
      mass: total mass, kg. root_body: the free-joint body id.
    """

    name: str
    spec_path: Path
    mjcf_path: Path
    mj_model: mujoco.MjModel
    mjx_model: object
    leg_joints: tuple
    leg_qpos: np.ndarray
    leg_dofs: np.ndarray
    mirror_index: np.ndarray
    mirror_sign: np.ndarray
    angle_limit: np.ndarray
    speed_limit: np.ndarray
    torque_limit: np.ndarray
    sole: dict
    sole_rect: tuple
    sole_polygon: np.ndarray | None
    collision: dict
    locked_qpos: np.ndarray
    mass: float
    root_body: int

    @property
    def joint_friction(self) -> np.ndarray:
        """(12,) N m, the MJCF's frictionloss of each leg joint: the Coulomb friction the
        planned torques overcome (`dynamics.joint_friction`); zeros for biped12."""
        return np.asarray(self.mj_model.dof_frictionloss[self.leg_dofs], dtype=float)

    @property
    def sole_halfplanes(self) -> np.ndarray:
        """(E, 3) the support region as half-planes (n_x, n_y, b): n . z <= b for a point z of
        the sole frame's xy plane, n a unit outward normal. The rectangle's in the order front,
        rear, left, right; a polygon's edge by edge."""
        if self.sole_polygon is None:
            rear, front, hw = self.sole_rect
            return np.array([[1.0, 0.0, front], [-1.0, 0.0, rear], [0.0, 1.0, hw], [0.0, -1.0, hw]])
        return halfplanes(self.sole_polygon)

    @property
    def sole_corners(self) -> np.ndarray:
        """Sole outline points in the sole frame, (2V, 3): the corners then the edge midpoints
        (the rectangle: 4 corners, then the rear, front, right and left midpoints)."""
        if self.sole_polygon is not None:
            v = self.sole_polygon
            mids = 0.5 * (v + np.roll(v, -1, axis=0))
            return np.concatenate([np.c_[v, np.zeros(len(v))], np.c_[mids, np.zeros(len(v))]])
        rear, front, hw = self.sole_rect
        xs, ys = (-rear, front), (-hw, hw)
        corners = [(x, y, 0.0) for x in xs for y in ys]
        mids = [
            (-rear, 0.0, 0.0),
            (front, 0.0, 0.0),
            ((front - rear) / 2, -hw, 0.0),
            ((front - rear) / 2, hw, 0.0),
        ]
        return np.array(corners + mids)

    def mirror(self, q: np.ndarray) -> np.ndarray:
        """Left/right mirror of leg values (..., 12): swap legs, flip roll and yaw."""
        return np.asarray(q)[..., self.mirror_index] * self.mirror_sign

    def describe(self) -> str:
        lines = [
            f"robot {self.name}: {self.mjcf_path}",
            f"  mass {self.mass:.2f} kg, "
            f"nq {self.mj_model.nq}, nv {self.mj_model.nv}, bodies {self.mj_model.nbody}",
        ]
        for k, n in enumerate(self.leg_joints):
            lo, hi = self.angle_limit[k]
            tl = self.torque_limit[k]
            lines.append(
                f"  {n:18s} range [{lo:+.2f}, {hi:+.2f}] rad  speed {self.speed_limit[k]:.2f}"
                f" rad/s  torque [{tl[0]:+.0f}, {tl[1]:+.0f}] N m  mirror "
                f"{'-' if self.mirror_sign[k] < 0 else '+'}{self.leg_joints[self.mirror_index[k]]}"
                + (f"  friction {self.joint_friction[k]:.2f} N m" if self.joint_friction[k] else "")
            )
        return "\n".join(lines)


def _resolve(name_or_path) -> Path:
    p = Path(name_or_path)
    if not p.is_absolute() and not p.exists() and (REPO / p).exists():
        p = REPO / p  # a path recorded relative to the repository (run.json), from anywhere
    if p.suffix == ".toml":
        return p
    if p.is_dir():
        return p / "robot.toml"
    cand = ASSETS / str(name_or_path) / "robot.toml"
    if cand.exists() or not p.exists():
        return cand
    return p


def _point(model, spec, where: str, file: Path) -> Point:
    if not isinstance(spec, dict) or not ({"site"} <= spec.keys() or {"body"} <= spec.keys()):
        raise RobotError(
            f"{file}: {where} must be {{site = NAME}} or {{body = NAME, offset = [x, y, z]}}"
        )
    if "site" in spec:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, spec["site"])
        if sid < 0:
            raise RobotError(f"{file}: {where}: site '{spec['site']}' is not in the MJCF")
        rot = _quat2mat(model.site_quat[sid])
        return Point(int(model.site_bodyid[sid]), model.site_pos[sid].copy(), rot, spec["site"])
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec["body"])
    if bid < 0:
        raise RobotError(f"{file}: {where}: body '{spec['body']}' is not in the MJCF")
    off = np.asarray(spec.get("offset", [0.0, 0.0, 0.0]), dtype=float)
    if off.shape != (3,):
        raise RobotError(f"{file}: {where}: offset must be 3 numbers")
    return Point(bid, off, np.eye(3), spec["body"])


def _quat2mat(q) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, dtype=float))
    return out.reshape(3, 3)


def _get(table, key, file, where, typ=None):
    if key not in table:
        raise RobotError(f"{file}: missing key '{where}{key}'")
    v = table[key]
    if typ is not None and not isinstance(v, typ):
        raise RobotError(f"{file}: key '{where}{key}' has the wrong type ({type(v).__name__})")
    return v


_SPEC_KEYS = {"mjcf", "legs", "sole", "collision", "locked", "limits"}
_LEG_KEYS = {"left", "right", "mirror_flip", "speed_limit"}
_SOLE_KEYS = {"left", "right", "rear", "front", "half_width", "polygon"}
_COLLISION_KEYS = {"left_knee", "right_knee", "left_ankle", "right_ankle"}


def _check_keys(table, allowed, file, where):
    for k in table:
        if k not in allowed:
            raise RobotError(f"{file}: unknown key '{where}{k}' (allowed: {sorted(allowed)})")


def _without_contacts(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the model whose geoms collide with nothing, for MJX: the optimisation never
    collides (the contact wrench is solved for), and MJX refuses some geom pairs that MuJoCo
    collides (Menagerie's cylinder-on-box feet, for example)."""
    m = copy.deepcopy(model)
    m.geom_contype[:] = 0
    m.geom_conaffinity[:] = 0
    if m.npair:  # explicit <pair>s pointed at a geom that collides with nothing
        m.pair_geom1[:] = m.pair_geom2[:] = 0
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return m


_LOADED: dict = {}  # resolved spec path -> (spec stat, MJCF stat, Robot)


def _stat(path: Path):
    st = path.stat()
    return st.st_mtime_ns, st.st_size


def load_robot(name_or_path="biped12") -> Robot:
    """Load a robot by name (a folder under assets/) or by the path of its robot.toml.

    A process loads each spec once: while its robot.toml and MJCF are unchanged on disk the
    same Robot comes back, so that the compiled programs keyed on it (every jit that takes the
    robot or a Problem) serve every case that names it.

    Raises:
      RobotError: one clear message naming the file and the item that is wrong.
    """
    file = _resolve(name_or_path)
    hit = _LOADED.get(file.resolve()) if file.exists() else None
    if hit is not None:
        spec_stat, mjcf_stat, robot = hit
        if robot.mjcf_path.exists() and (_stat(file), _stat(robot.mjcf_path)) == (
            spec_stat,
            mjcf_stat,
        ):
            return robot
    robot = _load(file, name_or_path)
    _LOADED[file.resolve()] = (_stat(file), _stat(robot.mjcf_path), robot)
    return robot


def _load(file: Path, name_or_path) -> Robot:
    spec, mjcf, model = _read_spec(file, name_or_path)
    root = int(model.jnt_bodyid[0])
    names, jids, flip, speed = _leg_joints(spec, file, mjcf, model)
    angle, torque = _limits(spec, file, model, names, jids)
    sole, rect, polygon, collision = _sole_and_collision(spec, file, model)
    qpos0 = _locked_qpos(spec, file, model, jids)
    _check_chains(file, model, root, jids, sole)
    with contextlib.redirect_stdout(io.StringIO()):  # MJX prints that its optional Warp
        from mujoco import mjx  # backend is missing; imported here, lazily: it imports jax

    return Robot(
        name=file.parent.name if file.name == "robot.toml" else file.stem,
        spec_path=file,
        mjcf_path=mjcf,
        mj_model=model,
        mjx_model=mjx.put_model(_without_contacts(model)),
        leg_joints=tuple(names),
        leg_qpos=model.jnt_qposadr[jids].astype(int),
        leg_dofs=model.jnt_dofadr[jids].astype(int),
        mirror_index=np.r_[np.arange(6, 12), np.arange(6)],
        mirror_sign=np.tile(np.where(np.array(flip, dtype=bool), -1.0, 1.0), 2),
        angle_limit=angle,
        speed_limit=np.tile(np.asarray(speed, dtype=float), 2),
        torque_limit=torque,
        sole=sole,
        sole_rect=rect,
        sole_polygon=polygon,
        collision=collision,
        locked_qpos=qpos0,
        mass=float(model.body_subtreemass[root]),
        root_body=root,
    )


def _read_spec(file: Path, name_or_path):
    """(the spec's TOML, the MJCF's path, its MjModel): both files read and the free joint
    checked."""
    if not file.exists():
        raise RobotError(f"{file}: robot spec not found (robot '{name_or_path}')")
    try:
        spec = tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as e:
        raise RobotError(f"{file}: TOML syntax error: {e}") from None
    _check_keys(spec, _SPEC_KEYS, file, "")
    mjcf = file.parent / _get(spec, "mjcf", file, "", str)
    if not mjcf.exists():
        raise RobotError(f"{file}: key 'mjcf': file {mjcf} not found")
    try:
        model = mujoco.MjModel.from_xml_path(str(mjcf))
    except ValueError as e:
        raise RobotError(f"{mjcf}: MuJoCo could not load it: {' '.join(str(e).split())}") from None
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1 or free[0] != 0:
        raise RobotError(f"{mjcf}: the first joint must be the (only) free joint of the pelvis")
    if model.dof_armature[:6].any() or model.dof_damping[:6].any():
        raise RobotError(f"{mjcf}: the free joint must have no armature or damping")
    return spec, mjcf, model


def _leg_joints(spec, file: Path, mjcf: Path, model):
    """(12 leg joint names left then right, their joint ids (12,), mirror_flip, speed_limit)."""
    legs = _get(spec, "legs", file, "", dict)
    _check_keys(legs, _LEG_KEYS, file, "legs.")
    names = []
    for side in SIDES:
        leg = _get(legs, side, file, "legs.", list)
        if len(leg) != 6:
            raise RobotError(f"{file}: legs.{side} must name 6 joints hip to foot, got {len(leg)}")
        names += [str(n) for n in leg]
    jids = []
    for n in names:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
        if j < 0:
            raise RobotError(f"{file}: joint '{n}' (legs) is not in the MJCF {mjcf.name}")
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise RobotError(f"{file}: leg joint '{n}' must be a hinge")
        jids.append(j)
    if len(set(jids)) != 12:
        raise RobotError(f"{file}: legs name a joint twice")
    flip = _get(legs, "mirror_flip", file, "legs.", list)
    speed = _get(legs, "speed_limit", file, "legs.", list)
    if len(flip) != 6 or len(speed) != 6:
        raise RobotError(
            f"{file}: legs.mirror_flip and legs.speed_limit need 6 entries (one per leg position)"
        )
    if any(float(s) <= 0 for s in speed):
        raise RobotError(f"{file}: legs.speed_limit must be positive")
    return names, np.array(jids), flip, speed


def _limits(spec, file: Path, model, names, jids):
    """(angle, torque) limits (12, 2): the MJCF's first, the spec's limits table overrides."""
    angle = np.full((12, 2), [-np.inf, np.inf])
    torque = np.full((12, 2), [-np.inf, np.inf])
    for k, j in enumerate(jids):
        if model.jnt_limited[j]:
            angle[k] = model.jnt_range[j]
        if model.jnt_actfrclimited[j]:
            torque[k] = model.jnt_actfrcrange[j]
        else:
            for a in range(model.nu):
                if model.actuator_trnid[a, 0] == j and model.actuator_forcelimited[a]:
                    torque[k] = model.actuator_forcerange[a] * abs(model.actuator_gear[a, 0])
    limits = spec.get("limits", {})
    for key, table in limits.items():
        if key not in ("torque", "range"):
            raise RobotError(f"{file}: unknown key 'limits.{key}' (allowed: torque, range)")
        for jn, lim in table.items():
            if jn not in names:
                raise RobotError(f"{file}: limits.{key}.{jn}: not a leg joint")
            if len(lim) != 2 or lim[0] >= lim[1]:
                raise RobotError(f"{file}: limits.{key}.{jn} must be [lo, hi] with lo < hi")
            (torque if key == "torque" else angle)[names.index(jn)] = lim
    for k, n in enumerate(names):
        if not np.isfinite(torque[k]).all():
            raise RobotError(
                f"{file}: joint '{n}' has no torque limit (MJCF actuatorfrcrange, "
                "an actuator forcerange or limits.torque)"
            )
        if not np.isfinite(angle[k]).all():
            raise RobotError(f"{file}: joint '{n}' has no angle range (MJCF range or limits.range)")
    return angle, torque


def _sole_and_collision(spec, file: Path, model):
    """(the sole sites per side, the sole rectangle (rear, front, half_width), the sole
    polygon or None, the self-collision points)."""
    sole_t = _get(spec, "sole", file, "", dict)
    _check_keys(sole_t, _SOLE_KEYS, file, "sole.")
    sole = {s: _point(model, _get(sole_t, s, file, "sole."), f"sole.{s}", file) for s in SIDES}
    polygon = None
    if "polygon" in sole_t:
        given = [k for k in ("rear", "front", "half_width") if k in sole_t]
        if given:
            raise RobotError(
                f"{file}: key 'sole.polygon' and 'sole.{given[0]}': give the sole as a polygon "
                "or as rear, front, half_width, not both"
            )
        polygon = _convex_hull(sole_t["polygon"], file)
        rect = (-float(polygon[:, 0].min()), float(polygon[:, 0].max()),
                float(np.abs(polygon[:, 1]).max()))  # fmt: skip
    else:
        rect = tuple(
            float(_get(sole_t, k, file, "sole.", (int, float)))
            for k in ("rear", "front", "half_width")
        )
        if min(rect) < 0 or rect[2] == 0 or rect[0] + rect[1] <= 0:
            raise RobotError(
                f"{file}: sole.rear, sole.front, sole.half_width must describe a rectangle"
            )
    coll_t = _get(spec, "collision", file, "", dict)
    _check_keys(coll_t, _COLLISION_KEYS, file, "collision.")
    collision = {
        k: _point(model, _get(coll_t, k, file, "collision."), f"collision.{k}", file)
        for k in sorted(_COLLISION_KEYS)
    }
    return sole, rect, polygon, collision


def halfplanes(polygon: np.ndarray) -> np.ndarray:
    """(V, 3) the edges of a convex counter-clockwise polygon (V, 2) as half-planes
    (n_x, n_y, b), n the unit outward normal: the polygon is n . z <= b for every edge."""
    edge = np.roll(polygon, -1, axis=0) - polygon
    n = np.stack([edge[:, 1], -edge[:, 0]], -1) / np.linalg.norm(edge, axis=1)[:, None]
    return np.concatenate([n, np.sum(n * polygon, axis=1, keepdims=True)], axis=1)


def _turn(a, b, c) -> float:
    """The z of (b - a) x (c - a): > 0 where a, b, c turn counter-clockwise."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _convex_hull(points, file: Path) -> np.ndarray:
    """The convex hull (V, 2), counter-clockwise, of the spec's sole.polygon (monotone chain);
    RobotError unless it is a list of [x, y] pairs enclosing an area with the sole point."""
    ok = isinstance(points, list) and all(
        isinstance(p, list) and len(p) == 2 and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
        for p in points
    )  # fmt: skip
    if not ok or len(points) < 3:
        raise RobotError(
            f"{file}: key 'sole.polygon' must be a list of at least 3 [x, y] points (m, sole frame)"
        )
    pts = sorted({(float(x), float(y)) for x, y in points})

    def chain(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 1e-15:
                out.pop()
            out.append(p)
        return out[:-1]

    hull = np.array(chain(pts) + chain(pts[::-1]))
    if len(hull) < 3:
        raise RobotError(f"{file}: key 'sole.polygon': the points are collinear (no area)")
    if (halfplanes(hull)[:, 2] <= 0).any():  # (0, 0) not strictly inside every edge
        raise RobotError(
            f"{file}: key 'sole.polygon': the sole point (0, 0) must lie inside the polygon"
        )
    return hull


def _locked_qpos(spec, file: Path, model, jids) -> np.ndarray:
    """The model's qpos0 with every joint that is not a leg joint at its nominal angle (the
    spec's locked table, else the MJCF's qpos0)."""
    qpos0 = model.qpos0.copy()
    for jn, val in spec.get("locked", {}).items():
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jn)
        if j < 0:
            raise RobotError(f"{file}: locked joint '{jn}' is not in the MJCF")
        if j in jids:
            raise RobotError(f"{file}: joint '{jn}' is a leg joint and cannot be locked")
        adr = model.jnt_qposadr[j]
        vals = np.atleast_1d(np.asarray(val, dtype=float))
        qpos0[adr : adr + len(vals)] = vals
    return qpos0


def _check_chains(file: Path, model, root: int, jids, sole) -> None:
    """Each leg must be one chain from the pelvis down to its sole."""
    for i, s in enumerate(SIDES):
        chain = [int(model.jnt_bodyid[j]) for j in jids[6 * i : 6 * i + 6]] + [sole[s].body]
        for a, b in zip(chain, chain[1:]):
            if a != b and a not in _ancestors(model, b):
                raise RobotError(
                    f"{file}: legs.{s} and sole.{s} must follow one chain hip to foot "
                    f"(body '{model.body(b).name}' is not below '{model.body(a).name}')"
                )
        if root not in _ancestors(model, chain[0]) and chain[0] != root:
            raise RobotError(f"{file}: legs.{s} is not attached to the free-joint body")


def _ancestors(model, body: int) -> set:
    out = set()
    while body > 0:
        body = int(model.body_parentid[body])
        out.add(body)
    return out
