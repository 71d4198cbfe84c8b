"""jaxwalk walk: stand, start, periodic steps, stop, on the paper gait and its start and stop
steps: tests/data/cases, copies of run.json and best.npz of results/paper/paper and
results/startstop/paper_{start,stop}, and of results/startstop/walk/walk.json with its two
folders pointed at those copies, as they were at commit 13af3a8 (the paper run of c37e605, start
106); the committed results have been rerun since, which these tests do not follow."""

from pathlib import Path

import numpy as np
import pytest

from jaxwalk import io, records
from jaxwalk.cli import main
from jaxwalk.config import Solver

CASES = Path(__file__).resolve().parent / "data" / "cases"


@pytest.fixture(scope="module")
def two_step_walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk")
    argv = ["walk", str(CASES / "paper"), "--startstop", str(CASES)]
    # no filmstrip: in this process mujoco was imported before MUJOCO_GL=egl could be set, and
    # a second offscreen context after a failed GLFW one can abort the process
    opts = ["--steps", "2", "--trials", "0", "--no-filmstrip", "--out", str(out)]
    assert main(argv + opts) == 0
    return out


def test_a_walk_from_standing_to_standing(two_step_walk):
    out = two_step_walk
    walk = records.read_walk(out)  # the schema of walk.json
    assert not walk["fell"] and walk["steps_completed"] == 4
    kinds = ["weight_shift", "start", "periodic", "periodic", "stop", "weight_shift"]
    assert [p["kind"] for p in walk["phases"]] == kinds
    ends = np.cumsum([1.0, 0.8, 0.8, 0.8, 0.8, 1.0])  # 1 s of double support (the default)
    for p, end in zip(walk["phases"], ends):
        assert np.isclose(p["end_s"], end) and p["end_s"] > p["start_s"]
        assert p["executed_cost"] > 0 and p["planned_cost"] > 0
    # both double-support phases re-checked with MuJoCo C (rule, footprints, limits)
    for check in walk["double_support_check"].values():
        assert check["dynamics_residual"] < 1e-8 and check["sole_pose_error"] < 1e-9
        # the limits hold to the steps' own rule: where the shift meets a step, the state and
        # the one wrench that carries it are that step's, certified to Solver.tol per unit
        assert max(v for k, v in check.items() if k.endswith("_excess")) <= Solver().tol
    for side in ("before", "after"):
        share = io.read_npz(out / f"weight_shift_{side}.npz")["share"]
        assert abs(share[-1 if side == "before" else 0]) < 1e-9  # right foot unloaded there
    # it comes to rest where the plan stops (generous bounds: a closed loop on any CPU)
    assert walk["stop_position_error"] < 0.05 and walk["final_com_speed"] < 0.1
    arrays = io.read_npz(out / "walk.npz")
    assert np.isclose(arrays["time"][-1], ends[-1] + walk["settle_s"], atol=0.01)
    assert walk["trials"] == [] and walk["trials_summary"]["n"] == 0
    assert walk["filmstrip"] is None and not (out / "filmstrip.png").exists()


def test_a_walk_needs_its_start_and_stop_steps(tmp_path, capsys):
    argv = ["walk", str(CASES / "paper"), "--startstop", str(tmp_path)]
    assert main(argv + ["--steps", "1", "--trials", "0", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "paper_start: missing run.json" in err[0]
    assert "jaxwalk startstop" in err[0]
    assert not (tmp_path / "w").exists()


def test_the_planned_walk_exports_as_one_trajectory(two_step_walk, tmp_path):
    """export on a walk folder: weight shift (both feet), start, 2 periodic, stop, weight shift,
    on the walk's footprints, continuous across every phase change, from standing over the
    midpoint of the first footprints to standing over the midpoint of the last."""
    assert main(["export", str(two_step_walk), "--rate", "100", "--out", str(tmp_path)]) == 0
    a = io.read_npz(tmp_path / "trajectory.npz")
    assert len(a["t"]) == 521  # 1 + 3.2 + 1 s at 100 Hz, both ends
    changes = np.flatnonzero(np.diff(a["stance"]) != 0) + 1
    np.testing.assert_allclose(a["t"][changes], [1.0, 1.8, 2.6, 3.4, 4.2], atol=1e-9)
    assert [int(a["stance"][i]) for i in [0, *changes]] == [2, 0, 1, 0, 1, 2]
    assert list(np.unique(a["step"])) == [0, 1, 2, 3]
    dt = 0.01
    for i in changes[[0, -1]]:  # into and out of double support: at rest, nothing jumps
        for key, rate in (("q", "qd"), ("qd", "qdd"), ("com", "com_vel")):
            jump = np.abs(a[key][i] - a[key][i - 1]).max()
            assert jump <= 1.5 * dt * np.abs(a[rate][i - 1 : i + 1]).max() + 1e-9, (key, i)
    weight = (a["force"] + a["force_other"])[:, 2]
    np.testing.assert_allclose(weight[[0, -1]], 50.0 * 9.81, rtol=1e-6)  # biped12, at rest
    single = a["stance"] < 2
    assert not a["force_other"][single].any()
    # over the midpoint of the soles (to 1e-9, test_double_support), which stand on the
    # nominal footprints to the steps' own rule (their swing-sole rows, Solver.tol in m)
    tol = Solver().tol
    np.testing.assert_allclose(a["com"][0][:2], [0.0, -0.09], atol=tol)
    np.testing.assert_allclose(a["com"][-1][:2], [0.9, -0.09], atol=tol)


def test_bad_walk_and_export_options_are_refused_in_one_line(tmp_path, capsys):
    argv = ["walk", str(CASES / "paper"), "--startstop", str(CASES)]
    assert main(argv + ["--weight-shift", "-1", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--weight-shift must be >= 0 s" in err[0]
    assert not (tmp_path / "w").exists()
    # a walk.json from before case_dir was recorded: named, nothing written
    old = tmp_path / "old_walk"
    old.mkdir()
    walk = io.read_json(CASES / "walk" / "walk.json")
    del walk["case_dir"]
    io.write_json(old / "walk.json", walk)
    assert main(["export", str(old), "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "walk.json: missing key 'case_dir'" in err[0]
    assert not (tmp_path / "e").exists()


def test_a_saved_walk_exports_from_any_folder(tmp_path, monkeypatch):
    """walk.json names its case and start/stop folders as they were given (relative to the
    repository root there); export finds them from the walk folder, wherever it runs."""
    monkeypatch.chdir(tmp_path)
    walk = CASES / "walk"
    assert main(["export", str(walk), "--rate", "20", "--out", str(tmp_path / "e")]) == 0
    a = io.read_npz(tmp_path / "e" / "trajectory.npz")
    end = records.read_walk(walk)["phases"][-1]["end_s"]
    assert len(a["t"]) == int(np.floor(end * 20 + 1e-9)) + 1
    assert a["stance"][0] == 2 and a["stance"][-1] == 2
