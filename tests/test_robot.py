"""Robot loading: biped12's names and indices, clear errors, and a robot nobody modelled here."""

import mujoco
import numpy as np
import pytest
from test_dynamics import c_reference, dynamics_op_by_op

from jaxwalk.robot import RobotError, load_robot


def test_biped12_layout(biped):
    assert biped.mj_model.nq == 19 and biped.mj_model.nv == 18
    np.testing.assert_array_equal(biped.leg_qpos, np.arange(7, 19))
    np.testing.assert_array_equal(biped.leg_dofs, np.arange(6, 18))
    assert biped.leg_joints[0] == "left_hip_yaw" and biped.leg_joints[11] == "right_ankle_roll"
    assert biped.mass == pytest.approx(50.0)
    np.testing.assert_array_equal(biped.mirror_sign[:6], [-1, -1, 1, 1, 1, -1])
    # mirroring twice is the identity, and the right leg's roll/yaw limits mirror the left's
    q = np.random.default_rng(0).normal(size=12)
    np.testing.assert_allclose(biped.mirror(biped.mirror(q)), q)
    lim = biped.angle_limit
    np.testing.assert_allclose(lim[7], -lim[1][::-1])
    assert biped.torque_limit[3, 1] == 176 and biped.torque_limit[0, 1] == 100
    assert biped.speed_limit[0] == pytest.approx(3.14) and biped.speed_limit[3] == 2.0
    assert biped.sole_corners.shape == (8, 3)


def write_spec(tmp_path, text, mjcf=None):
    src = (load_robot("biped12").spec_path.parent / "biped12.xml").read_text()
    (tmp_path / "r.xml").write_text(mjcf or src)
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


SPEC = (
    (load_robot.__globals__["ASSETS"] / "biped12" / "robot.toml")
    .read_text()
    .replace('mjcf = "biped12.xml"', 'mjcf = "r.xml"')
)


@pytest.mark.parametrize(
    "edit, message",
    [
        (('"left_knee", "left_ankle_pitch"', '"left_kne", "left_ankle_pitch"'), "joint 'left_kne'"),
        (
            ('"left_knee", "left_ankle_pitch", ', '"left_ankle_pitch", '),
            "legs.left must name 6 joints",
        ),
        (('left = { site = "left_sole" }', 'left = { site = "left_heel" }'), "site 'left_heel'"),
        (("rear = 0.07\n", ""), "sole.rear"),
        (("[limits]", "[limits]\ntorque = { left_knee = [10, -10] }"), "limits.torque.left_knee"),
        (("[legs]", "colour = 1\n[legs]"), "unknown key 'colour'"),
    ],
)
def test_bad_specs_name_the_file_and_item(tmp_path, edit, message):
    spec = write_spec(tmp_path, SPEC.replace(*edit))
    with pytest.raises(RobotError) as e:
        load_robot(spec)
    assert message in str(e.value) and str(spec) in str(e.value)


def test_missing_files(tmp_path):
    with pytest.raises(RobotError, match="robot spec not found"):
        load_robot("no_such_robot")
    spec = tmp_path / "robot.toml"
    spec.write_text(SPEC)
    with pytest.raises(RobotError, match="r.xml not found"):
        load_robot(spec)


# A humanoid-like robot nobody modelled here: pitch-roll-yaw hips, both ankle joints on one body,
# tilted body frames, offset joint anchors, a waist and arms that are not leg joints (locked),
# sole and collision points given as body + offset.
OTHER = """
<mujoco>
  <compiler angle="radian"/>
  <default><joint limited="true" range="-2 2" actuatorfrcrange="-300 300" armature="0.01"
                  damping="0.5"/></default>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <inertial pos="0.01 0 0.05" mass="20" diaginertia="0.4 0.3 0.2"/>
      <body name="chest" pos="0 0 0.3">
        <joint name="waist" axis="0 0 1"/>
        <inertial pos="0 0 0.1" mass="8" diaginertia="0.1 0.1 0.05"/>
        <body name="arm" pos="0 0.2 0.1"><joint name="shoulder" type="ball" limited="false"/>
          <inertial pos="0 0 -0.2" mass="2" diaginertia="0.02 0.02 0.002"/></body>
      </body>
      SIDE_L
      SIDE_R
    </body>
  </worldbody>
</mujoco>
"""
LEG = """
      <body name="S_hip" pos="0 Y 0" quat="0.995 0.0998 0 0">
        <joint name="S_hp" axis="0 1 0"/><joint name="S_hr" axis="1 0 0" pos="0 0 0.02"/>
        <inertial pos="0 0 -0.02" mass="1" diaginertia="0.002 0.002 0.002"/>
        <body name="S_thigh" quat="0.995 -0.0998 0 0">
          <joint name="S_hy" axis="0 0 1"/>
          <inertial pos="0.01 0 -0.18" mass="5" diaginertia="0.06 0.06 0.01"/>
          <body name="S_shank" pos="0 0 -0.4">
            <joint name="S_kn" axis="0 1 0" pos="0 0 0.01"/>
            <inertial pos="0 0 -0.2" mass="3" diaginertia="0.04 0.04 0.004"/>
            <body name="S_foot" pos="0 0 -0.42">
              <joint name="S_ap" axis="0 1 0"/><joint name="S_ar" axis="0.995 0 0.0998"/>
              <inertial pos="0.03 0 -0.05" mass="1.2" diaginertia="0.003 0.006 0.006"/>
            </body>
          </body>
        </body>
      </body>"""
OTHER_SPEC = """
mjcf = "r.xml"
[legs]
left = ["l_hp", "l_hr", "l_hy", "l_kn", "l_ap", "l_ar"]
right = ["r_hp", "r_hr", "r_hy", "r_kn", "r_ap", "r_ar"]
mirror_flip = [false, true, true, false, false, true]
speed_limit = [5, 5, 5, 5, 5, 5]
[sole]
left = { body = "l_foot", offset = [0.0, 0.0, -0.08] }
right = { body = "r_foot", offset = [0.0, 0.0, -0.08] }
rear = 0.08
front = 0.14
half_width = 0.05
[collision]
left_knee = { body = "l_shank" }
right_knee = { body = "r_shank" }
left_ankle = { body = "l_foot" }
right_ankle = { body = "r_foot" }
[locked]
waist = 0.1
shoulder = [0.9801, 0.0, 0.1987, 0.0]
"""


@pytest.mark.parametrize("stance", ["left", "right"])
def test_a_robot_written_only_as_a_spec_loads_and_matches_mj_inverse(tmp_path, stance):
    xml = OTHER.replace("SIDE_L", LEG.replace("S_", "l_").replace("Y", "0.1")).replace(
        "SIDE_R", LEG.replace("S_", "r_").replace("Y", "-0.1")
    )
    robot = load_robot(write_spec(tmp_path, OTHER_SPEC, xml))
    assert robot.mass == pytest.approx(20 + 8 + 2 + 2 * 10.2)
    rng = np.random.default_rng(8)
    q, qd, qdd = rng.uniform(-0.6, 0.6, (3, 5, 12))
    out = dynamics_op_by_op(robot, q, qd, qdd * 10, stance)
    m = robot.mj_model
    waist = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "waist")]
    np.testing.assert_allclose(out.qpos[:, waist], 0.1)
    body = robot.sole[stance].body
    site_point = robot.sole[stance].offset
    rows = np.r_[0:6, robot.leg_dofs]
    for i in range(5):
        d, qfrc, _ = c_reference(robot, out.qpos[i], out.qvel[i], out.qacc[i], 0)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ site_point
        np.testing.assert_allclose(point, 0, atol=1e-12)
        mujoco.mj_jac(m, d, jp, jr, point, body)
        tau_full = np.zeros(m.nv)
        tau_full[robot.leg_dofs] = out.tau[i]
        rhs = tau_full + np.vstack([jp, jr]).T @ np.asarray(out.wrench[i])
        np.testing.assert_allclose(rhs[rows], qfrc[rows], atol=1e-8 * np.abs(qfrc).max())


def test_a_robot_outside_assets_is_recorded_so_that_it_resolves_from_anywhere(
    tmp_path, monkeypatch
):
    import shutil

    from jaxwalk.config import CaseConfig
    from jaxwalk.robot import ASSETS, load_robot
    from jaxwalk.search import _rel, _robot_of

    shutil.copytree(ASSETS / "biped12", tmp_path / "mine")
    spec = tmp_path / "mine" / "robot.toml"
    robot = load_robot(spec)
    recorded = _robot_of(CaseConfig(name="c", robot=str(spec)), robot)
    assert recorded == str(spec.resolve()) and load_robot(recorded).name == robot.name
    named = load_robot("biped12")
    assert _robot_of(CaseConfig(name="c"), named) == "biped12"
    # a path inside the repository is recorded relative to its root and resolves from any cwd
    assert _rel(named.mjcf_path) == "assets/biped12/biped12.xml"
    monkeypatch.chdir(tmp_path)
    assert load_robot("assets/biped12/robot.toml").spec_path.resolve() == named.spec_path.resolve()
