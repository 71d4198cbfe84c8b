"""A sole given as a polygon (robot.toml: sole.polygon): the ZMP constraint, the outline points
of the floor constraint, the MuJoCo C re-check, the report and the simulation use it."""

from pathlib import Path

import numpy as np
import pytest
from test_robot import SPEC, write_spec

from jaxwalk import io
from jaxwalk import problem as P
from jaxwalk.config import CaseConfig
from jaxwalk.report import _shrunk
from jaxwalk.robot import RobotError, load_robot
from jaxwalk.verify import constraint_check

STEP = Path(__file__).resolve().parent / "data" / "walkable_step.npz"
RECT = "rear = 0.07\nfront = 0.12\nhalf_width = 0.0475\n"


def with_sole(tmp_path, polygon: str):
    assert RECT in SPEC
    return load_robot(write_spec(tmp_path, SPEC.replace(RECT, f"polygon = {polygon}\n")))


def test_a_polygon_is_its_convex_hull_counter_clockwise(tmp_path):
    # biped12's rectangle, shuffled, with a point inside and one on an edge
    r = with_sole(
        tmp_path,
        "[[0.12, 0.0475], [-0.07, -0.0475], [0.0, 0.0], [0.12, -0.0475], [-0.07, 0.0475],"
        " [0.05, 0.0475]]",
    )
    np.testing.assert_allclose(
        r.sole_polygon, [[-0.07, -0.0475], [0.12, -0.0475], [0.12, 0.0475], [-0.07, 0.0475]]
    )
    assert r.sole_rect == pytest.approx((0.07, 0.12, 0.0475))  # the bounding box
    h = r.sole_halfplanes
    np.testing.assert_allclose(np.linalg.norm(h[:, :2], axis=1), 1.0)
    # every vertex lies on its two edges' lines and inside all the others
    d = r.sole_polygon @ h[:, :2].T - h[:, 2]
    assert np.all(d <= 1e-12) and np.all(np.sum(np.abs(d) < 1e-12, axis=1) == 2)


def test_the_rectangle_as_a_polygon_gives_the_rectangle_constraints(tmp_path, biped, paper):
    """Same rows (in the polygon's edge order) at a paper-case step's via points."""
    poly = with_sole(
        tmp_path, "[[-0.07, -0.0475], [0.12, -0.0475], [0.12, 0.0475], [-0.07, 0.0475]]"
    )
    ctrl = io.read_npz(STEP)["ctrl"]
    rows = {}
    for name, robot in (("rect", biped), ("poly", poly)):
        problem = P.make_problem(robot, CaseConfig(name="paper"))
        ev = P.evaluate(problem, ctrl, problem.via_basis)
        rows[name] = np.asarray(P.group_blocks(problem, ev)["zmp"])  # (via points, edges)
    np.testing.assert_allclose(np.sort(rows["poly"], -1), np.sort(rows["rect"], -1), atol=1e-12)


def test_a_triangle_constrains_the_zmp_to_the_triangle(tmp_path):
    r = with_sole(tmp_path, "[[-0.05, -0.04], [0.1, 0.0], [-0.05, 0.04]]")
    assert len(r.sole_halfplanes) == 3 and r.sole_corners.shape == (6, 3)
    inside, outside = np.array([0.0, 0.0]), np.array([0.09, 0.03])  # outside, in the bounding box
    h = r.sole_halfplanes
    assert np.max(h[:, :2] @ inside - h[:, 2]) < 0 < np.max(h[:, :2] @ outside - h[:, 2])
    # the MuJoCo C re-check measures the same: a wrench whose ZMP is `outside` violates
    best = {k: np.zeros((1, n)) for k, n in (("qpos", 19), ("qvel", 18), ("qacc", 18))}
    best["qpos"][:, 3] = 1.0
    best["qpos"][:, 2] = 0.8
    wrench = np.zeros((2, 6))
    wrench[:, 2] = 500.0
    for i, z in enumerate((inside, outside)):
        wrench[i, 3], wrench[i, 4] = z[1] * 500.0, -z[0] * 500.0  # ZMP (-t_y / f_z, t_x / f_z)
    got = [
        constraint_check(
            r, best, np.zeros((1, 12)), wrench[i : i + 1], zmp_margin=0.0, friction=0.6,
            torsion_radius=0.05, knee_distance=0.0, ankle_distance=0.0,
        )["zmp"]
        for i in range(2)
    ]  # fmt: skip
    assert got[0] == 0.0 and got[1] > 0.005


def test_the_report_draws_the_polygon_shrunk_by_the_margin():
    tri = np.array([[-0.05, -0.04], [0.1, 0.0], [-0.05, 0.04]])
    inner = _shrunk(tri, 0.01)
    edge = np.roll(tri, -1, axis=0) - tri
    n = np.stack([edge[:, 1], -edge[:, 0]], -1) / np.linalg.norm(edge, axis=1)[:, None]
    dist = inner @ n.T - np.sum(n * tri, axis=1)  # signed distance of each new vertex to each edge
    assert np.all(dist <= -0.01 + 1e-12) and np.all(np.sum(np.isclose(dist, -0.01), 1) == 2)


@pytest.mark.parametrize(
    "polygon, message",
    [
        ("[[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]]", "collinear"),
        ("[[0.1, 0.05], [0.2, 0.05], [0.2, 0.1]]", r"sole point \(0, 0\) must lie inside"),
        ("[[0.1, 0.05], [0.2]]", "at least 3 \\[x, y\\] points"),
        ('"square"', "at least 3 \\[x, y\\] points"),
    ],
)
def test_bad_polygons_name_the_key(tmp_path, polygon, message):
    with pytest.raises(RobotError, match=f"robot.toml: key 'sole.polygon'.*{message}"):
        with_sole(tmp_path, polygon)


def test_a_polygon_and_a_rectangle_are_refused_together(tmp_path):
    spec = SPEC.replace(RECT, RECT + "polygon = [[-0.05, -0.04], [0.1, 0.0], [-0.05, 0.04]]\n")
    with pytest.raises(RobotError, match="'sole.polygon' and 'sole.rear'.*not both"):
        load_robot(write_spec(tmp_path, spec))


def test_feet_without_geoms_walk_on_a_prism_over_the_polygon(tmp_path, biped):
    """biped12's rectangle given as a polygon, the foot geoms removed: a prism carries the robot
    as the rectangle's box does."""
    import mujoco
    from test_sim_model import SPEC as SPEC_OF_BIPED12
    from test_sim_model import write_robot

    from jaxwalk.simulate import Reference, SimSettings, sim_model, simulate

    def no_feet(spec):
        for side in ("left", "right"):
            for g in list(spec.body(f"{side}_foot").geoms):
                spec.delete(g)

    poly = "[[-0.07, -0.0475], [0.12, -0.0475], [0.12, 0.0475], [-0.07, 0.0475]]"
    walks = []
    for sole in (RECT, f"polygon = {poly}\n"):
        spec = SPEC_OF_BIPED12.replace(RECT, sole)
        robot = load_robot(write_robot(tmp_path, no_feet, lambda _, spec=spec: spec))
        m, _ = sim_model(robot, SimSettings().errors, np.random.default_rng(0))
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "jaxwalk_left_sole_box")
        kind = mujoco.mjtGeom.mjGEOM_BOX if sole == RECT else mujoco.mjtGeom.mjGEOM_MESH
        assert m.geom_type[g] == kind
        ref = Reference.from_plan(robot, io.read_npz(STEP), 0.30, 0.18)
        walks.append(simulate(robot, ref, SimSettings(steps=3)))
    assert all(not w.fell and w.steps_completed == 3 for w in walks)
    np.testing.assert_allclose(walks[1].cost_per_step, walks[0].cost_per_step, rtol=0.02)
