"""jaxwalk export: the paper optimum on a uniform grid, as a controller reads it.

The case folders are tests/data/cases: copies of run.json and best.npz of results/paper/paper
(commit c37e605, start 106, 6.31 J) and results/startstop/paper_start, so that a rerun of the
committed results cannot change what these tests check."""

from pathlib import Path

import numpy as np
import pytest

from jaxwalk import io
from jaxwalk.cli import main
from jaxwalk.export import export_trajectory

CASES = Path(__file__).resolve().parent / "data" / "cases"
PAPER = CASES / "paper"
START = CASES / "paper_start"


@pytest.fixture(scope="module")
def three_steps():
    return export_trajectory(PAPER, rate=500.0, steps=3)


def test_the_first_step_is_the_saved_plan(three_steps):
    """At 500 Hz the first step's samples are best.npz's (401 over 0.8 s), which jaxwalk verify
    re-checks with mj_inverse: the same torques, ZMP, COM and contact force."""
    a = three_steps
    best = io.read_npz(PAPER / "best.npz")
    k = len(best["t"]) - 1  # the sample at t_f belongs to the next step
    np.testing.assert_allclose(a["t"][:k], best["t"][:k], atol=1e-12)
    assert (a["step"][:k] == 0).all() and (a["stance"][:k] == 0).all()
    for key, ref in (
        ("tau", best["tau"]),
        ("zmp", best["zmp"]),
        ("com", best["com"]),
        ("force", best["wrench"][:, :3]),
    ):
        np.testing.assert_allclose(a[key][:k], ref[:k], atol=1e-8, err_msg=key)
    np.testing.assert_allclose(a["qd"][:k], best["qvel"][:k][:, best["leg_dofs"]], atol=1e-9)


def test_odd_steps_are_the_mirror_on_the_right_foot(three_steps):
    from jaxwalk.robot import load_robot

    a, robot = three_steps, load_robot("biped12")
    first, second = (np.flatnonzero(a["step"] == k) for k in (0, 1))
    np.testing.assert_allclose(a["q"][second], robot.mirror(a["q"][first]), atol=1e-12)
    np.testing.assert_allclose(a["tau"][second], robot.mirror(a["tau"][first]), atol=1e-9)
    assert (a["stance"][second] == 1).all()
    # ZMP on the right sole at (stride, -width) for the whole second step
    zmp = a["zmp"][second] - np.array([0.30, -0.18])
    np.testing.assert_allclose(zmp * [1, -1], a["zmp"][first], atol=1e-9)


def test_the_walk_is_continuous_across_the_support_changes(three_steps):
    """One walk, not three steps: angles, rates and the COM carry on across every support change
    (the periodic condition and the footprint offsets agree), and the COM velocity is the
    derivative of the COM."""
    a = three_steps
    dt = 1 / 500.0
    for i in np.flatnonzero(np.diff(a["step"])):  # last sample of a step, first of the next
        for key, rate in (("q", "qd"), ("qd", "qdd"), ("com", "com_vel")):
            jump = np.abs(a[key][i + 1] - a[key][i]).max()
            assert jump <= 1.5 * dt * np.abs(a[rate][i : i + 2]).max() + 1e-9, (key, i)
    fd = (a["com"][2:] - a["com"][:-2]) / (2 * dt)
    inside = a["step"][2:] == a["step"][:-2]  # central differences within one step
    np.testing.assert_allclose(fd[inside], a["com_vel"][1:-1][inside], atol=2e-3)


def test_csv_and_npz_hold_the_same_samples(tmp_path, capsys):
    assert (
        main(["export", str(PAPER), "--rate", "200", "--steps", "2", "--out", str(tmp_path)]) == 0
    )
    lines = (tmp_path / "trajectory.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:4] == ["t", "step", "stance", "q_left_hip_yaw"]
    assert header[-4:] == ["force_z", "force_other_x", "force_other_y", "force_other_z"]
    assert len(header) == 3 + 4 * 12 + 3 + 3 + 2 + 3 + 3
    table = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    npz = io.read_npz(tmp_path / "trajectory.npz")
    assert len(table) == len(npz["t"]) == 321  # 1.6 s at 200 Hz, both ends
    np.testing.assert_allclose(table[:, 0], npz["t"], atol=1e-6)
    np.testing.assert_allclose(table[:, 3:15], npz["q"], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(table[:, -6:-3], npz["force"], rtol=1e-8)
    assert not table[:, -3:].any()  # one sole on the floor throughout
    assert list(npz["joints"])[0] == "left_hip_yaw"


def test_a_fixed_step_exports_one_step_only(tmp_path, capsys):
    assert main(["export", str(START), "--steps", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--steps must be 1" in err[0] and "config.periodic" in err[0]
    assert not (tmp_path / "trajectory.csv").exists()
    a = export_trajectory(START, rate=100.0, steps=1)
    assert len(a["t"]) == 81 and (a["step"] == 0).all()
    np.testing.assert_allclose(a["qd"][0], 0.0, atol=1e-12)  # it starts standing still
