"""Study files (jaxwalk.studies) from tiny fake sweep folders laid out as results.md."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest
from fakes import run_record, sim_record

from jaxwalk import io, records, studies

MASS = 50.0
BASE = run_record()  # the required fields the tests below do not set


def write_case(
    folder,
    *,
    stride=0.3,
    step_time=0.8,
    width=0.18,
    n_ctrl=6,
    seed=0,
    n_starts=4,
    best_cost=None,
    wall_s=10.0,
    solve_s=None,
    warm=None,
    ctrl=None,
    complete=True,
):
    """A case folder with the keys the studies read; best_cost None: no start converged.

    warm: optional (source, n_warm, best_from, best_random_cost) of the warm starts.
    complete False: solutions.npz and best.npz only, no run.json (an interrupted case).
    """
    n_conv = 0 if best_cost is None else 2
    rng = np.random.default_rng(seed + int(1000 * stride) + int(100 * step_time))
    if ctrl is None:
        ctrl = rng.normal(size=(12, n_ctrl))
    cost = np.full(n_starts, np.nan)
    converged = np.zeros(n_starts, bool)
    if n_conv:
        cost[:n_conv] = [best_cost, best_cost + 1.0]
        converged[:n_conv] = True
    source, n_warm, best_from, best_random = warm or (None, 0, "arc" if n_conv else None, None)
    io.write_npz(
        folder / "solutions.npz",
        ctrl=np.repeat(ctrl[None], n_starts, 0),
        cost=cost,
        converged=converged,
        init=np.array(["warm"] * n_warm + ["arc"] * (n_starts - n_warm)),
    )
    k = 5
    io.write_npz(
        folder / "best.npz",
        t=np.linspace(0, step_time, k),
        qpos=np.zeros((k, 19)),
        qvel=np.zeros((k, 18)),
        qacc=np.zeros((k, 18)),
        tau=np.ones((k, 12)),
        wrench=np.zeros((k, 6)),
        zmp=np.zeros((k, 2)),
        com=np.zeros((k, 3)),
        cost=np.float64(np.nan if best_cost is None else best_cost),
        ctrl=ctrl,
    )
    if not complete:
        return folder
    run = {
        "config": {
            "name": folder.name,
            "robot": "biped12",
            "stride": stride,
            "width": width,
            "step_time": step_time,
            "n_ctrl": n_ctrl,
            "n_via": 4,
            "n_starts": n_starts,
            "seed": seed,
            "init": "arc",
            "periodic": True,
            "warm_starts": n_warm,
            "constraints": {"zmp_margin": 0.02},
            "solver": {"max_outer": 1},
        },
        "robot": {**BASE["robot"], "mass": MASS},
        "timing": {
            **BASE["timing"],
            "wall_s": wall_s,
            "compile_s": 1.0,
            "solve_s": solve_s or wall_s / 2,
        },  # fmt: skip
        "summary": {
            "n_converged": n_conv,
            "best_cost": best_cost,
            "best_index": 0 if n_conv else -1,
            "cost_of_transport": (
                None if best_cost is None else best_cost / (MASS * 9.81 * stride)
            ),
            "versions": {"jaxwalk": "0.1.0"},
            "warm_start": {
                "source": source,
                "n_warm": n_warm,
                "n_warm_converged": min(n_warm, n_conv),
                "n_random_converged": n_conv - min(n_warm, n_conv),
                "best_from": best_from,
                "best_random_cost": best_random,
            },
            "converged_cost": (
                None
                if best_cost is None
                else {"min": best_cost, "median": best_cost + 0.5, "max": best_cost + 1}
            ),
        },
    }
    records.write_run(folder, run)
    return folder


def write_sweep(out, cases, study):
    io.write_json(
        out / "sweep.json", {"config_path": "sweeps/x.toml", "study": study, "cases": cases}
    )


A, B, TAU, C0 = 1.0, 2.0, 3.0, 30.0
NP = [6, 8, 10, 12, 14, 16, 20]


def model(n):
    return C0 * (A + B * math.exp(-n / TAU))


@pytest.fixture
def np_sweep(tmp_path):
    """Np x seeds 0, 1 on an exact exponential; np06_seed2 did not converge; np20_seed2 is
    interrupted."""
    out = tmp_path / "np"
    names = []
    for n in NP:
        for seed in (0, 1):
            name = f"np{n:02d}_seed{seed}"
            write_case(out / name, n_ctrl=n, seed=seed, best_cost=model(n), wall_s=10.0 + n)
            names.append(name)
    write_case(out / "np06_seed2", n_ctrl=6, seed=2, best_cost=None, wall_s=7.0)
    write_case(out / "np20_seed2", n_ctrl=20, seed=2, best_cost=1.0, complete=False)
    names += ["np06_seed2", "np20_seed2"]
    write_sweep(out, names, "np_study")
    return out


def test_fit_exponential_recovers_parameters():
    x = np.array([6, 8, 10, 12, 14, 16, 20], float)
    fit = studies.fit_exponential(x, 0.9 + 4.0 * np.exp(-x / 2.5))
    assert fit["a"] == pytest.approx(0.9, rel=1e-3)
    assert fit["b"] == pytest.approx(4.0, rel=1e-3)
    assert fit["tau"] == pytest.approx(2.5, rel=1e-3)
    assert fit["rmse"] < 1e-6 and fit["fitted_on"] == 7 and not fit["tau_at_bound"]
    few = studies.fit_exponential([6, 6, 8, 8], [1.2, 1.3, 1.0, 1.1])  # 2 distinct Np
    assert few["tau"] is None and few["a"] is None and "distinct" in few["note"]


def test_np_study(np_sweep):
    written = studies.write_study(np_sweep)
    assert [p.name for p in written] == ["np_study.json", "np_study.png", "np_study.md"]
    s = io.read_json(np_sweep / "np_study.json")
    for key in (
        "n_ctrl",
        "best_cost",
        "executions",
        "lowest_cost",
        "normalised_best",
        "fit",
        "wall_s_total",
        "finding",
    ):
        assert key in s
    assert s["n_ctrl"] == NP
    assert s["best_cost"] == pytest.approx([model(n) for n in NP])
    assert s["lowest_cost"] == pytest.approx(model(20))
    assert s["normalised_best"] == pytest.approx([model(n) / model(20) for n in NP])
    assert s["missing"] == ["np20_seed2"]
    assert len(s["executions"]) == 15
    assert s["wall_s_total"] == pytest.approx(sum(2 * (10.0 + n) for n in NP) + 7.0)
    failed = [e for e in s["executions"] if e["case"] == "np06_seed2"]
    assert failed[0]["best_cost"] is None and failed[0]["n_converged"] == 0
    assert set(failed[0]) >= {"case", "n_ctrl", "seed", "n_starts", "n_converged", "wall_s"}

    fit = s["fit"]
    lowest = A + B * math.exp(-20 / TAU)  # the data are normalised to the Np = 20 cost
    assert set(fit) >= {"formula", "a", "b", "tau", "rmse", "fitted_on"}
    assert fit["fitted_on"] == 14  # converged executions only
    assert fit["a"] == pytest.approx(A / lowest, rel=1e-3)
    assert fit["b"] == pytest.approx(B / lowest, rel=1e-3)
    assert fit["tau"] == pytest.approx(TAU, rel=1e-3)

    gain = (model(12) - model(20)) / model(12)
    assert f"{100 * gain:.1f} %" in s["finding"]
    assert f"{100 * (model(6) - model(12)) / model(6):.1f} %" in s["finding"]
    assert (np_sweep / "np_study.png").stat().st_size > 10_000
    md = studies.markdown(np_sweep)
    assert md == (np_sweep / "np_study.md").read_text() and "| Np |" in md


def test_np_study_without_converged_np(tmp_path):
    out = tmp_path / "np"
    write_case(out / "np06_seed0", n_ctrl=6, best_cost=None)
    write_case(out / "np08_seed0", n_ctrl=8, best_cost=40.0)
    write_case(out / "np10_seed0", n_ctrl=10, best_cost=32.0)
    write_case(out / "np12_seed0", n_ctrl=12, best_cost=31.0)
    write_sweep(out, ["np06_seed0", "np08_seed0", "np10_seed0", "np12_seed0"], "np_study")
    studies.np_study(out)
    s = io.read_json(out / "np_study.json")
    assert s["best_cost"][0] is None and s["normalised_best"][0] is None
    assert s["normalised_best"][1:] == pytest.approx([40 / 31, 32 / 31, 1.0])
    assert s["fit"]["fitted_on"] == 3
    assert "Np = 6" in s["finding"]  # named as not converged
    assert s["gains"]["smallest_np"] == 8


def test_write_study_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="sweep.json"):
        studies.write_study(tmp_path)
    io.write_json(tmp_path / "sweep.json", {"study": "library"})
    with pytest.raises(ValueError, match="sweep.json.*'cases'"):
        studies.write_study(tmp_path)
    write_sweep(tmp_path, ["a"], "bogus")
    with pytest.raises(ValueError, match="sweep.json.*'study'"):
        studies.write_study(tmp_path)
    write_sweep(tmp_path, ["a"], None)
    assert studies.write_study(tmp_path) == []
    write_case(tmp_path / "a", n_ctrl=6, best_cost=1.0)
    run = io.read_json(tmp_path / "a" / "run.json")
    del run["config"]["n_ctrl"]
    io.write_json(tmp_path / "a" / "run.json", run)
    write_sweep(tmp_path, ["a"], "np_study")
    with pytest.raises(ValueError, match="run.json.*config.n_ctrl"):
        studies.write_study(tmp_path)


STRIDES, TIMES = [0.1, 0.175, 0.25], [0.6, 0.8]


def lib_name(s, t):
    return f"s{s:.3f}_t{t:.2f}"


@pytest.fixture
def lib_sweep(tmp_path):
    """3 strides x 2 step times: (0.25, 0.8) infeasible, (0.175, 0.6) interrupted."""
    out = tmp_path / "library"
    names = []
    for t in TIMES:
        for s in STRIDES:
            name = lib_name(s, t)
            names.append(name)
            cost = None if (s, t) == (0.25, 0.8) else 100 * s + 10 * t
            warm = None if not names[:-1] else (names[0], 2, cost and "warm", cost and cost + 0.5)
            write_case(
                out / name,
                stride=s,
                step_time=t,
                best_cost=cost,
                warm=warm,
                wall_s=5.0,
                complete=(s, t) != (0.175, 0.6),
            )
    write_sweep(out, names, "library")
    return out


def test_library(lib_sweep):
    written = studies.write_study(lib_sweep)
    assert [p.name for p in written] == ["library.csv", "library.json", "library.png", "library.md"]
    with open(lib_sweep / "library.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == [
        "stride", "step_time", "width", "n_ctrl", "best_cost", "cost_of_transport", "converged",
        "n_converged", "wall_s", "case", "n_starts", "warm_source", "n_warm", "best_from",
        "sim_steps", "sim_fell", "sim_cost_per_step",
    ]  # fmt: skip
    assert len(rows) == 1 + 5  # the interrupted point has no row
    table = {r[9]: dict(zip(rows[0], r)) for r in rows[1:]}
    bad = table[lib_name(0.25, 0.8)]
    assert bad["converged"] == "false" and bad["best_cost"] == "" and bad["cost_of_transport"] == ""
    good = table[lib_name(0.1, 0.8)]
    assert good["converged"] == "true" and float(good["best_cost"]) == pytest.approx(18.0)
    assert float(good["cost_of_transport"]) == pytest.approx(18.0 / (MASS * 9.81 * 0.1))
    assert good["warm_source"] == lib_name(0.1, 0.6) and good["best_from"] == "warm"
    first = table[lib_name(0.1, 0.6)]
    assert first["warm_source"] == "" and first["n_warm"] == "0"
    assert first["sim_steps"] == "" and first["sim_cost_per_step"] == ""  # not simulated

    s = io.read_json(lib_sweep / "library.json")
    assert s["strides"] == STRIDES and s["step_times"] == TIMES
    assert s["status"] == [
        ["converged", "missing", "converged"],
        ["converged", "converged", "uncertified"],
    ]
    assert s["best_cost"][0][0] == pytest.approx(16.0) and s["best_cost"][1][2] is None
    assert s["cost_of_transport"][1][2] is None and s["best_cost"][0][1] is None
    assert s["missing"] == [lib_name(0.175, 0.6)]
    assert s["wall_s_total"] == pytest.approx(25.0)
    assert s["n_converged_points"] == 4 and s["n_best_from_warm"] == 3
    assert s["points"][1]["warm_start"]["n_warm"] == 2
    assert (lib_sweep / "library.png").stat().st_size > 10_000
    assert "no certified start" in studies.markdown(lib_sweep)


def test_a_pooled_sweep_reports_its_own_wall_time_not_the_sum_of_its_cases(lib_sweep):
    """The cases of a sweep share pools side by side, so their run.json wall_s overlap: the
    sweep's time is sweep.json's wall_s (written when `jaxwalk sweep` ends); without it the sum
    is given as a sum."""
    studies.library(lib_sweep)
    assert io.read_json(lib_sweep / "library.json")["sweep_wall_s"] is None
    text = (lib_sweep / "library.md").read_text()
    assert "wall times add up to 25 s (the sweep's own is not recorded)" in text
    sweep = io.read_json(lib_sweep / "sweep.json")
    io.write_json(lib_sweep / "sweep.json", {**sweep, "wall_s": 12.4})
    studies.library(lib_sweep)
    assert io.read_json(lib_sweep / "library.json")["sweep_wall_s"] == pytest.approx(12.4)
    assert "add up to 25 s)" in (lib_sweep / "library.md").read_text()
    assert "Sweep wall time 12 s" in (lib_sweep / "library.md").read_text()


def test_library_without_cold_sibling_writes_no_comparison(lib_sweep):
    studies.library(lib_sweep)
    assert not (lib_sweep / "warm_vs_cold.json").exists()


def test_warm_vs_cold(tmp_path):
    lib, cold = tmp_path / "library", tmp_path / "library_cold"
    src = lib_name(0.1, 0.6)
    write_case(lib / src, stride=0.1, step_time=0.6, best_cost=9.0, wall_s=50.0)
    w = (src, 16, "warm", 10.4)
    write_case(lib / "a", stride=0.2, best_cost=10.05, wall_s=40.0, solve_s=20.0, warm=w)
    write_case(lib / "b", stride=0.3, best_cost=21.0, wall_s=60.0, solve_s=30.0, warm=w)
    write_case(lib / "c", stride=0.4, best_cost=None, wall_s=30.0, warm=w)
    write_case(cold / "a", stride=0.2, best_cost=10.0, wall_s=100.0, solve_s=80.0, n_starts=8)
    write_case(cold / "b", stride=0.3, best_cost=20.0, wall_s=200.0, solve_s=150.0, n_starts=8)
    write_case(cold / "c", stride=0.4, best_cost=30.0, wall_s=100.0, n_starts=8)
    write_case(cold / "d", stride=0.5, best_cost=30.0, n_starts=8)  # not in the library
    write_case(cold / "e", stride=0.5, best_cost=30.0, n_starts=8)
    write_case(lib / "e", stride=0.55, best_cost=30.0)  # same name, another gait

    path = studies.warm_vs_cold(lib, cold)
    assert path == lib / "warm_vs_cold.json"
    r = io.read_json(path)
    rows = {row["case"]: row for row in r["rows"]}
    assert sorted(rows) == ["a", "b", "c"]
    assert rows["a"]["cold"] == {
        "best_cost": 10.0, "wall_s": 100.0, "solve_s": 80.0, "n_starts": 8, "n_converged": 2,
    }  # fmt: skip
    assert rows["a"]["warm"]["n_warm"] == 16 and rows["a"]["warm"]["best_from"] == "warm"
    assert rows["a"]["warm"]["best_random_cost"] == 10.4
    assert rows["a"]["wall_ratio"] == pytest.approx(0.4)
    assert rows["a"]["cost_diff"] == pytest.approx(0.05)
    assert rows["a"]["warm_as_good"] and not rows["b"]["warm_as_good"]
    assert rows["c"]["cost_diff"] is None and not rows["c"]["warm_as_good"]
    assert r["median_wall_ratio"] == pytest.approx(0.3)  # 0.4, 0.3, 0.3
    assert r["median_cost_diff"] == pytest.approx((0.05 + 1.0) / 2)
    assert r["median_solve_ratio"] == pytest.approx(0.25)  # 0.25, 0.2, 15/50
    assert r["n_warm_as_good"] == 1
    assert {s["case"] for s in r["skipped"]} == {"d", "e"}

    # The library study picks the cold sibling folder up.
    write_sweep(lib, [src, "a", "b", "c"], "library")
    assert lib / "warm_vs_cold.json" in studies.write_study(lib)


def test_studies_import_no_jax():
    code = "import sys, jaxwalk.studies, jaxwalk.library; sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_library_reads_the_closed_loop_columns(lib_sweep):
    case = lib_sweep / lib_name(0.1, 0.8)
    records.write_sim(case, sim_record(steps_completed=10, fell=False, executed_cost_mean=19.5))
    studies.library(lib_sweep)
    with open(lib_sweep / "library.csv", newline="") as f:
        table = {r["case"]: r for r in csv.DictReader(f)}
    row = table[lib_name(0.1, 0.8)]
    assert (row["sim_steps"], row["sim_fell"], float(row["sim_cost_per_step"])) == (
        "10",
        "false",
        19.5,
    )
