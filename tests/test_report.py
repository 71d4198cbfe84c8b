"""The report, from a synthetic but physically plausible case folder laid out as results.md."""

import struct
import subprocess
import sys

import numpy as np
import pytest
from fakes import run_record

from jaxwalk import io, report
from jaxwalk.config import CaseConfig

SOLE = {"rear": 0.07, "front": 0.12, "half_width": 0.0475}


def virtual_floor(x, stride, c):
    """problem.md's floor along the swing line: 0 on the grown footprints, h_c between."""
    gaps = [
        np.maximum(
            x0 - SOLE["rear"] - c.footprint_margin - x, x - x0 - SOLE["front"] - c.footprint_margin
        ).clip(0)
        for x0 in (-stride, stride)
    ]
    return c.floor_clearance * np.clip(np.minimum(*gaps) / c.floor_ramp, 0, 1)


def write_case(folder, *, n_starts=60, baseline_cost=None, seed=0):
    """A case folder: one left-stance step of a 50 kg biped, built from sinusoids."""
    cfg = CaseConfig(name=folder.name, n_starts=n_starts)
    stride, width, tf = cfg.stride, cfg.width, cfg.step_time
    rng = np.random.default_rng(seed)

    t = np.linspace(0.0, tf, 201)
    s = t / tf
    bump = np.sin(np.pi * s) ** 2
    # swing sole: -stride -> +stride at rest at both ends, lifted over the virtual floor
    x = -stride + 2 * stride * (s - np.sin(2 * np.pi * s) / (2 * np.pi))
    swing_sole = np.stack([x, np.full_like(x, -width), 0.08 * bump], axis=-1)
    pitch = 0.1 * np.sin(2 * np.pi * s) * bump  # heel first up, then down (rad)
    outline = np.array(
        [
            [dx, dy]
            for dx in (-SOLE["rear"], 0.025, SOLE["front"])
            for dy in (-SOLE["half_width"], SOLE["half_width"])
        ]
    )
    corners = np.empty((t.size, outline.shape[0], 3))
    corners[..., 0] = x[:, None] + outline[:, 0] * np.cos(pitch)[:, None]
    corners[..., 1] = -width + outline[:, 1]
    corners[..., 2] = swing_sole[:, None, 2] - outline[:, 0] * np.sin(pitch)[:, None]
    floor_x = np.linspace(-stride - 0.2, stride + 0.2, 401)

    qvel = np.zeros((t.size, 18))
    leg_dofs = np.arange(6, 18)
    qvel[:, leg_dofs[9]] = 0.5 * np.pi / tf * np.sin(2 * np.pi * s) * 1.0  # swing knee, ~1.96
    qvel[:, leg_dofs[3]] = -0.4 * np.sin(2 * np.pi * s)  # stance knee
    com = np.stack(
        [
            -stride / 2 + stride * s,
            -0.07 - 0.04 * s + 0.05 * np.sin(np.pi * s),  # ends where the mirrored step starts
            0.85 + 0.01 * np.cos(2 * np.pi * s),
        ],
        axis=-1,
    )
    zmp = np.stack([-0.03 + 0.11 * s, 0.02 * np.sin(2 * np.pi * s)], axis=-1)
    tau = 20 * np.sin(2 * np.pi * np.outer(s, np.arange(1, 13)) / 6)
    wrench = np.zeros((t.size, 6))
    wrench[:, 2] = 50 * 9.81

    init = np.array(["line", "arc"] * (n_starts // 2))
    converged = rng.random(n_starts) < np.where(init == "arc", 0.8, 0.2)
    cost = 12.0 + 30.0 * rng.random(n_starts) ** 2
    cost[~converged & (rng.random(n_starts) < 0.5)] = np.nan  # failed starts
    best_index = int(np.flatnonzero(converged)[np.argmin(cost[converged])])

    io.write_npz(
        folder / "solutions.npz",
        ctrl=rng.normal(size=(n_starts, 12, 12)),
        cost=cost,
        max_violation=np.where(converged, 1e-4, 0.05),
        converged=converged,
        iterations=rng.integers(100, 3000, n_starts),
        init_ctrl=rng.normal(size=(n_starts, 12, 12)),
        init=init,
    )
    io.write_npz(
        folder / "best.npz",
        t=t,
        qpos=np.zeros((t.size, 19)),
        qvel=qvel,
        qacc=np.zeros((t.size, 18)),
        tau=tau,
        wrench=wrench,
        zmp=zmp,
        com=com,
        cost=np.float64(cost[best_index]),
        swing_sole=swing_sole,
        swing_corners=corners,
        floor_x=floor_x,
        floor_z=virtual_floor(floor_x, stride, cfg.constraints),
        leg_dofs=leg_dofs,
    )
    convergence = {
        s: {
            "n_starts": int(np.sum(init == s)),
            "n_converged": int(np.sum(converged & (init == s))),
            "rate": float(np.mean(converged[init == s])),
            "best_cost": float(np.min(cost[converged & (init == s)])),
        }
        for s in ("line", "arc")
    }
    summary = {
        "n_converged": int(converged.sum()),
        "best_cost": float(cost[best_index]),
        "best_index": best_index,
        "cost_of_transport": float(cost[best_index] / (50.0 * 9.81 * stride)),
        "versions": {"jaxwalk": "0.1.0", "jax": "0.10.2", "mujoco": "3.17.0"},
        "convergence": convergence,
        "constraint_margins": {
            "joint_speed": {"max_violation": 0.0, "unit": "rad/s", "min_margin": 0.04},
            "zmp": {"max_violation": 2e-4, "unit": "m", "min_margin": -2e-4},
            "floor": {"max_violation": 0.0, "unit": "m", "min_margin": 0.003},
        },
    }
    if baseline_cost is not None:
        summary["baseline_cost"] = baseline_cost
    io.write_json(
        folder / "run.json",
        {
            "config": cfg.to_dict(),
            "robot": {
                **run_record()["robot"],  # mjcf, sites, leg joints, 50 kg
                "speed_limit": [3.14, 2, 2, 2, 2, 2] * 2,
                "torque_limit": [[-t, t] for t in [100, 176, 176, 176, 176, 100] * 2],
                "angle_limit": [[-0.5, 0.5]] * 12,
                "sole": SOLE,
            },
            "timing": {
                "wall_s": 95.2,
                "compile_s": 40.1,
                "solve_s": 51.7,
                "iterations": {"outer": 30, "inner": 2400},
                "device": "cpu",
                "dtype": "float32",
            },
            "summary": summary,
        },
    )
    return folder


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", data[16:24])


def test_report_case_writes_every_figure_and_the_summary(tmp_path):
    folder = write_case(tmp_path / "paper", baseline_cost=35.0)
    written = report.report_case(folder)
    assert [p.name for p in written] == [*report.FIGURES, "summary.md"]
    for name in report.FIGURES:
        path = folder / name
        width, height = png_size(path)
        assert 600 <= width <= 1600 and 400 <= height <= 1200, (name, width, height)
        assert path.stat().st_size > 20_000, name
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # no temporary files

    run = io.read_json(folder / "run.json")
    text = (folder / "summary.md").read_text()
    best = run["summary"]["best_cost"]
    assert f"**{best:.2f} J/step**" in text
    n_conv = run["summary"]["n_converged"]
    assert f"{n_conv} / 60 ({100 * n_conv / 60:.1f} %)" in text
    for s, c in run["summary"]["convergence"].items():
        rate = f"{100 * c['n_converged'] / c['n_starts']:.1f} %"
        assert f"| {s} | {c['n_starts']} | {c['n_converged']} | {rate} |" in text
    assert f"{best / 0.8:.1f} W" in text and "0.375 m/s" in text
    assert "| zmp | 0.0002 | yes | -0.0002 | - | m |" in text
    assert "capture-point controller | 35.00 J/step" in text
    assert "| wall | 95.2 s |" in text and "| mujoco | 3.17.0 |" in text


def test_summary_skips_missing_optional_fields(tmp_path):
    folder = write_case(tmp_path / "bare")
    run = io.read_json(folder / "run.json")
    for key in ("convergence", "constraint_margins"):  # optional in records.SummaryRecord
        del run["summary"][key]
    run["summary"]["cost_of_transport"] = None
    del run["robot"]["speed_limit"]
    io.write_json(folder / "run.json", run)
    report.report_case(folder)
    text = (folder / "summary.md").read_text()
    assert "## Constraint margins" not in text
    assert "## Convergence by initial guess" in text  # rebuilt from solutions.npz's init
    assert "(E / (m g stride), dimensionless)" in text  # from mass and stride


def test_no_converged_start(tmp_path):
    folder = write_case(tmp_path / "none")
    sol = io.read_npz(folder / "solutions.npz")
    sol["converged"][:] = False
    sol["cost"][:] = np.nan
    io.write_npz(folder / "solutions.npz", **sol)
    run = io.read_json(folder / "run.json")
    run["summary"].update(best_cost=None, best_index=-1, n_converged=0)
    io.write_json(folder / "run.json", run)
    report.report_case(folder)
    assert "no converged start" in (folder / "summary.md").read_text()


def test_report_dir_covers_every_case_and_skips_unfinished_ones(tmp_path):
    write_case(tmp_path / "a")
    write_case(tmp_path / "b", seed=1)
    (tmp_path / "c").mkdir()  # an interrupted case: no run.json yet
    written = report.report_dir(tmp_path)
    sweep_summary = written.pop()  # the sweep-level table comes last
    assert sweep_summary == tmp_path / "summary.md"
    text = sweep_summary.read_text()
    assert "[a](a/summary.md)" in text and "[b](b/summary.md)" in text and "/c/" not in text
    assert sorted({p.parent.name for p in written}) == ["a", "b"]
    assert len(written) == 2 * (len(report.FIGURES) + 1)
    assert report.report_dir(tmp_path / "a") == written[: len(written) // 2]  # one case folder


def test_missing_best_npz_is_named(tmp_path):
    folder = write_case(tmp_path / "paper")
    (folder / "best.npz").unlink()
    with pytest.raises(FileNotFoundError, match="best.npz"):
        report.report_dir(tmp_path)


def test_missing_field_is_named(tmp_path):
    folder = write_case(tmp_path / "paper")
    best = io.read_npz(folder / "best.npz")
    del best["swing_corners"]
    io.write_npz(folder / "best.npz", **best)
    with pytest.raises(report.ReportError, match="best.npz lacks 'swing_corners'"):
        report.report_case(folder)


def test_empty_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no case folders"):
        report.report_dir(tmp_path)


def test_report_and_config_never_import_jax():
    code = "import sys, jaxwalk.report, jaxwalk.config; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_same_gait_from_another_init_is_listed_beside(tmp_path):
    write_case(tmp_path / "a")
    b = write_case(tmp_path / "b", seed=1)
    run = io.read_json(b / "run.json")
    run["config"]["init"] = "line"
    run["summary"]["convergence"] = {
        "line": {"n_starts": 60, "n_converged": 7, "rate": 7 / 60, "best_cost": 9.5}
    }
    io.write_json(b / "run.json", run)
    report.report_dir(tmp_path)
    text = (tmp_path / "a" / "summary.md").read_text()
    assert "| line (case b) | 60 | 7 | 11.7 % | 9.50 |" in text


def test_equality_groups_match_the_problem():
    from jaxwalk import problem

    assert report.EQUALITY_GROUPS == problem.EQ_GROUPS


def test_stalled_starts_are_not_counted_on_the_budget():
    # 4 starts: certified, out of linearisations, and two stalled under SQP steps; run.json's
    # own counts are those of a run before n_stalled (all three "on the budget"): the summary
    # goes by the solutions' counters
    solver = {**CaseConfig("case").to_dict()["solver"], "max_evals": 1000, "sqp_rounds": 2}
    run = run_record(config={"solver": solver}, summary={"n_converged": 1})
    run["summary"].update(n_stopped_on_test=1, n_stopped_on_budget=3, n_failed=0)
    sol = {
        "cost": np.array([5.0, 7.0, 8.0, 9.0]),
        "converged": np.array([True, False, False, False]),
        "stopped_on_test": np.array([True, False, False, False]),
        "failed": np.zeros(4, bool),
        "evaluations": np.array([200, 1000, 400, 737]),
        "outer": np.array([150, 700, 300, 485]),
    }
    text = report.summary_markdown(run, sol)
    line = "1 on the solver's test, 1 on the budget, 2 stalled (no step left), 0 failed"
    assert line in text
    # without the counters the summary's own counts stand
    old = {k: sol[k] for k in ("cost", "converged")}
    assert "1 on the solver's test, 3 on the budget, 0 failed" in report.summary_markdown(run, old)
