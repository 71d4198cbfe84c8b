"""`simulate` builds its own simulation model from any robot spec (`simulate.sim_spec`): a robot
file written the way MuJoCo Menagerie ships them walks as biped12 does."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from jaxwalk import io
from jaxwalk.robot import ASSETS, RobotError, load_robot
from jaxwalk.simulate import (
    Reference,
    SimSettings,
    control_model,
    sim_model,
    sim_spec,
    simulate,
    sole_site,
)

STEP = Path(__file__).resolve().parent / "data" / "walkable_step.npz"
STRIDE, WIDTH = 0.30, 0.18
SPEC = (ASSETS / "biped12" / "robot.toml").read_text()


def write_robot(folder: Path, edit, spec_edit=lambda s: s) -> Path:
    """biped12's MJCF changed by edit(MjSpec), with its robot.toml changed by spec_edit."""
    spec = mujoco.MjSpec.from_file(str(ASSETS / "biped12" / "biped12.xml"))
    edit(spec)
    (folder / "biped12.xml").write_text(spec.to_xml())
    (folder / "robot.toml").write_text(spec_edit(SPEC))
    return folder / "robot.toml"


def as_menagerie_ships(spec):
    """No geom collides (contact pairs live in the scene file), collision geoms in hidden group
    3, position servos instead of torque motors, a keyframe whose ctrl names them."""
    for g in spec.geoms:
        g.contype = g.conaffinity = 0
        g.group = 3
    for a in spec.actuators:
        a.set_to_position(kp=100.0)


def sole_by_body(text: str) -> str:
    """The sole points given as body + offset (no site in the MJCF names them)."""
    for side in ("left", "right"):
        text = text.replace(
            f'{side} = {{ site = "{side}_sole" }}',
            f'{side} = {{ body = "{side}_foot", offset = [0.0, 0.0, -0.1] }}',
        )
    return text


def walk(robot, steps=3):
    ref = Reference.from_plan(robot, io.read_npz(STEP), STRIDE, WIDTH)
    return simulate(robot, ref, SimSettings(steps=steps))


@pytest.fixture(scope="module")
def biped12_walk(biped):
    return walk(biped)


def test_a_robot_as_menagerie_ships_it_walks_as_biped12(tmp_path, biped12_walk):
    robot = load_robot(write_robot(tmp_path, as_menagerie_ships, sole_by_body))
    assert (robot.mj_model.geom_contype == 0).all()  # as shipped: the feet would not touch
    got = walk(robot)
    assert not biped12_walk.fell and biped12_walk.steps_completed == 3
    assert not got.fell and got.steps_completed == 3
    # the same model once sim_spec has rebuilt it: the same walk, to rounding
    np.testing.assert_allclose(got.cost_per_step, biped12_walk.cost_per_step, rtol=1e-6)


def test_feet_without_geoms_stand_on_the_spec_sole_rectangle(tmp_path, biped12_walk):
    """Meshes removed: the foot bodies have no geom at all (their inertials are explicit), so
    a box over the spec's sole rectangle carries the robot."""

    def no_feet(spec):
        for side in ("left", "right"):
            for g in list(spec.body(f"{side}_foot").geoms):
                spec.delete(g)

    robot = load_robot(write_robot(tmp_path, no_feet))
    m, _ = sim_model(robot, SimSettings().errors, np.random.default_rng(0))
    boxes = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"jaxwalk_{s}_sole_box") for s in
             ("left", "right")]  # fmt: skip
    assert min(boxes) >= 0 and (m.geom_contype[boxes] == 1).all()
    np.testing.assert_allclose(m.body_mass, robot.mj_model.body_mass)  # the box is massless
    got = walk(robot)
    assert not got.fell and got.steps_completed == 3
    # the same contact plane as biped12's plates (which set their own friction and solref):
    # after the first landing, the same walk to a few per cent
    np.testing.assert_allclose(
        np.median(got.cost_per_step), np.median(biped12_walk.cost_per_step), rtol=0.03
    )


def test_the_motors_are_torques_and_never_clamp_the_servo_damping(biped):
    m, _ = sim_model(biped, SimSettings().errors, np.random.default_rng(0))
    assert m.nu == 12
    assert (m.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED).all()
    assert (m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE).all()
    assert not m.actuator_ctrllimited.any() and not m.actuator_forcelimited.any()
    legs = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in biped.leg_joints]
    assert biped.mj_model.jnt_actfrclimited[legs].all()  # biped12.xml limits them
    assert not m.jnt_actfrclimited[legs].any()  # lifted for the simulation


def test_sole_sites_are_the_spec_sole_points(tmp_path, biped):
    robot = load_robot(write_robot(tmp_path, lambda s: None, sole_by_body))
    m = control_model(robot)
    d = mujoco.MjData(m)
    d.qpos[:] = robot.locked_qpos
    mujoco.mj_kinematics(m, d)
    for side in ("left", "right"):
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, sole_site(side))
        pt = robot.sole[side]
        want = d.xpos[pt.body] + d.xmat[pt.body].reshape(3, 3) @ pt.offset
        np.testing.assert_allclose(d.site_xpos[sid], want, atol=1e-12)


def add_neck(spec):
    """A 2 kg head on a hinge above the pelvis: a joint that is not a leg joint."""
    head = spec.body("pelvis").add_body()
    head.name, head.pos = "head", [0.0, 0.0, 0.4]
    head.mass, head.inertia, head.ipos = 2.0, [0.01, 0.01, 0.01], [0.1, 0.0, 0.0]
    neck = head.add_joint()
    neck.name, neck.type, neck.axis = "neck", mujoco.mjtJoint.mjJNT_HINGE, [0.0, 1.0, 0.0]
    neck.range = [-1.0, 1.0]


def test_locked_joints_are_held_at_their_nominal_angle(tmp_path):
    spec = SPEC.replace("[locked]\n", "[locked]\nneck = 0.3\n")
    robot = load_robot(write_robot(tmp_path, add_neck, lambda _: spec))
    m, _ = sim_model(robot, SimSettings().errors, np.random.default_rng(0))
    d = mujoco.MjData(m)
    neck = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "neck")]
    d.qpos[:] = robot.locked_qpos
    assert d.qpos[neck] == pytest.approx(0.3)
    free = mujoco.MjData(m)  # the same model with the equality constraint off
    free.qpos[:] = robot.locked_qpos
    free.eq_active[:] = 0
    for _ in range(600):  # 1.2 s: the unpowered robot falls onto the floor
        mujoco.mj_step(m, d)
        mujoco.mj_step(m, free)
    assert abs(d.qpos[neck] - 0.3) < 0.01
    assert abs(free.qpos[neck] - 0.3) > 0.1


def test_a_joint_that_cannot_be_held_is_refused(tmp_path):
    def ball_neck(spec):
        add_neck(spec)
        spec.joint("neck").type = mujoco.mjtJoint.mjJNT_BALL
        spec.joint("neck").range = [0.0, 1.0]

    robot = load_robot(write_robot(tmp_path, ball_neck))
    with pytest.raises(RobotError, match=r"robot\.toml: joint 'neck' .* cannot be held"):
        sim_spec(robot)


def test_check_reports_what_the_simulation_model_changes(tmp_path, capsys):
    from jaxwalk import cli

    path = write_robot(tmp_path, as_menagerie_ships, sole_by_body)
    assert cli.main(["check", "--robot", str(path)]) == 0
    out = capsys.readouterr().out
    assert "12 torque motors on the leg joints" in out
    assert "left foot: 2 geom(s) of its body touch the floor" in out
