"""jaxwalk walk: stand, start, periodic steps, stop, on the committed paper gait and its start
and stop steps (results/startstop)."""

from pathlib import Path

import numpy as np

from jaxwalk import io, records
from jaxwalk.cli import main

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_a_walk_from_standing_to_standing(tmp_path, capsys):
    out = tmp_path / "walk"
    argv = ["walk", str(RESULTS / "paper" / "paper"), "--startstop", str(RESULTS / "startstop")]
    # no filmstrip: in this process mujoco was imported before MUJOCO_GL=egl could be set, and
    # a second offscreen context after a failed GLFW one can abort the process
    opts = ["--steps", "2", "--trials", "0", "--no-filmstrip", "--out", str(out)]
    assert main(argv + opts) == 0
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
        assert max(v for k, v in check.items() if k.endswith("_excess")) < 1e-8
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
    argv = ["walk", str(RESULTS / "paper" / "paper"), "--startstop", str(tmp_path)]
    assert main(argv + ["--steps", "1", "--trials", "0", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "paper_start: missing run.json" in err[0]
    assert "jaxwalk startstop" in err[0]
    assert not (tmp_path / "w").exists()
