"""GaitLibrary (jaxwalk.library) on a tiny fake library folder."""

import numpy as np
import pytest
from fakes import run_record

from jaxwalk import io, records
from jaxwalk.library import GaitLibrary

STRIDES, TIMES = (0.2, 0.3, 0.4), (0.6, 0.8)
INFEASIBLE = (0.4, 0.8)


def name(s, t):
    return f"s{s:.3f}_t{t:.2f}"


def write_point(folder, stride, step_time, ctrl, *, converged=True, n_ctrl=None):
    """A complete case folder of one grid point with best ctrl (12, Np)."""
    n_ctrl = n_ctrl or ctrl.shape[1]
    io.write_npz(
        folder / "solutions.npz",
        ctrl=ctrl[None],
        cost=np.array([5.0 if converged else np.nan]),
        converged=np.array([converged]),
        init=np.array(["arc"]),
    )
    io.write_npz(
        folder / "best.npz",
        t=np.linspace(0.0, step_time, 4),
        qpos=np.full((4, 19), stride),
        tau=np.ones((4, 12)),
        cost=np.float64(5.0),
        ctrl=ctrl,
    )
    run = run_record(
        config={
            "name": folder.name,
            "stride": stride,
            "width": 0.18,
            "step_time": step_time,
            "n_ctrl": n_ctrl,
            "n_starts": 1,
        },  # fmt: skip
        summary={
            "n_converged": int(converged),
            "best_cost": 5.0 if converged else None,
            "cost_of_transport": 0.1 if converged else None,
        },
    )
    records.write_run(folder, run)


@pytest.fixture
def lib_dir(tmp_path):
    """3 strides x 2 step times, (0.4, 0.8) infeasible; ctrl[point] keyed by (s, t)."""
    rng = np.random.default_rng(0)
    ctrl, names = {}, []
    for t in TIMES:
        for s in STRIDES:
            ctrl[s, t] = rng.normal(size=(12, 6))
            names.append(name(s, t))
            write_point(tmp_path / names[-1], s, t, ctrl[s, t], converged=(s, t) != INFEASIBLE)
    io.write_json(
        tmp_path / "sweep.json", {"config_path": None, "study": "library", "cases": names}
    )
    return tmp_path, ctrl


def test_load_and_point(lib_dir):
    folder, _ = lib_dir
    lib = GaitLibrary.load(folder)
    assert lib.strides == STRIDES and lib.step_times == TIMES and len(lib) == 6
    assert lib.point(0.3, 0.8) == folder / name(0.3, 0.8)
    assert lib.point(0.3 + 1e-12, 0.8) == folder / name(0.3, 0.8)
    assert not lib.grid_point(*INFEASIBLE).converged
    with pytest.raises(ValueError, match=r"nearest grid points: \(0\.2 m, 0\.6 s\)"):
        lib.point(0.21, 0.6)
    with pytest.raises(AttributeError):
        lib.folder = folder  # frozen


def test_trajectory(lib_dir):
    folder, ctrl = lib_dir
    lib = GaitLibrary.load(folder)
    traj = lib.trajectory(0.2, 0.8)
    assert np.array_equal(traj["ctrl"], ctrl[0.2, 0.8]) and traj["t"][-1] == 0.8
    with pytest.raises(ValueError, match="no certified start"):
        lib.trajectory(*INFEASIBLE)


def test_warm_start(lib_dir):
    folder, ctrl = lib_dir
    lib = GaitLibrary.load(folder)
    exact = lib.warm_start(0.3, 0.6)
    assert np.array_equal(exact, ctrl[0.3, 0.6])  # a grid point: its own ctrl, exactly
    cell = [ctrl[s, t] for s in (0.2, 0.3) for t in TIMES]
    np.testing.assert_allclose(lib.warm_start(0.25, 0.7), np.mean(cell, 0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(  # on a grid line: between the 2 points, linear
        lib.warm_start(0.275, 0.6), 0.25 * ctrl[0.2, 0.6] + 0.75 * ctrl[0.3, 0.6], atol=1e-12
    )
    # A cell with the infeasible corner: the nearest converged point's ctrl instead.
    assert np.array_equal(lib.warm_start(0.37, 0.75), ctrl[0.3, 0.8])
    grid = r"stride 0\.2 \.\. 0\.4 m, step time 0\.6 \.\. 0\.8 s"
    with pytest.raises(ValueError, match="outside.*" + grid):
        lib.warm_start(0.45, 0.7)
    with pytest.raises(ValueError, match="outside"):
        lib.warm_start(0.3, 0.5)


def test_warm_start_mixed_n_ctrl_falls_back_to_nearest(tmp_path):
    rng = np.random.default_rng(1)
    ctrl = {}
    for s in (0.2, 0.3):
        for t in TIMES:
            ctrl[s, t] = rng.normal(size=(12, 8 if (s, t) == (0.3, 0.8) else 6))
            write_point(tmp_path / name(s, t), s, t, ctrl[s, t])
    lib = GaitLibrary.load(tmp_path)  # no sweep.json: every complete case folder
    assert len(lib) == 4 and lib.missing == ()
    assert np.array_equal(lib.warm_start(0.22, 0.65), ctrl[0.2, 0.6])


def test_missing_files(tmp_path, lib_dir):
    with pytest.raises(FileNotFoundError, match="no such gait library folder"):
        GaitLibrary.load(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    (empty / "s0.200_t0.60").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"empty: no complete case folder.*best\.npz"):
        GaitLibrary.load(empty)

    folder, _ = lib_dir
    (folder / name(0.2, 0.6) / "run.json").unlink()  # interrupted: listed, not complete
    lib = GaitLibrary.load(folder)
    assert lib.missing == (name(0.2, 0.6),) and len(lib) == 5
    with pytest.raises(ValueError, match="not a complete grid point"):
        lib.point(0.2, 0.6)
    with pytest.raises(ValueError, match="not a complete grid point"):
        lib.trajectory(0.2, 0.6)

    best = io.read_npz(folder / name(0.3, 0.6) / "best.npz")
    del best["ctrl"]
    io.write_npz(folder / name(0.3, 0.6) / "best.npz", **best)
    with pytest.raises(ValueError, match=r"best\.npz: lacks array 'ctrl'"):
        GaitLibrary.load(folder).warm_start(0.3, 0.6)


def test_lazy_reexport():
    import jaxwalk

    assert jaxwalk.GaitLibrary is GaitLibrary and "GaitLibrary" in jaxwalk.__all__


def test_mixed_widths_are_refused(tmp_path):
    ctrl = np.zeros((12, 6))
    for s, folder in ((0.2, "a"), (0.3, "b")):
        (tmp_path / folder).mkdir()
        write_point(tmp_path / folder, s, 0.8, ctrl)
    run = io.read_json(tmp_path / "b" / "run.json")
    run["config"]["width"] = 0.24
    io.write_json(tmp_path / "b" / "run.json", run)
    with pytest.raises(ValueError, match="different widths"):
        GaitLibrary.load(tmp_path)
