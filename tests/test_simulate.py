"""Closed-loop execution in MuJoCo and the capture-point baseline."""

import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from jaxwalk import io
from jaxwalk.capture_point import lipm_step, swing_path
from jaxwalk.simulate import (
    DEFAULT_ERRORS,
    Gains,
    ModelErrors,
    Reference,
    SimSettings,
    _mirror_qpos,
    _site_of,
    control_model,
    positive_work,
    simulate,
)

# A step known to walk with any reasonable stabiliser: the paper case's best step of an earlier
# solver (22.86 J, stride 0.30 m, width 0.18 m, high swing, bent knees). The simulator is tested
# on it; the certified 6.31 J optimum (paper_optimum.npz) tests the default gains.
STEP = Path(__file__).resolve().parent / "data" / "walkable_step.npz"
STRIDE, WIDTH = 0.30, 0.18


@pytest.fixture(scope="module")
def reference(biped):
    return Reference.from_plan(biped, io.read_npz(STEP), STRIDE, WIDTH)


def test_positive_work_hand_computed():
    # joint 0: tau = 2, qd = 3 for 0.5 s -> 3 J; joint 1: negative power -> 0;
    # then tau = -1, qd = -4 for 0.25 s on joint 1 -> 1 J.
    dt = np.array([0.5, 0.25])
    tau = np.array([[2.0, 1.0], [0.0, -1.0]])
    qd = np.array([[3.0, -5.0], [7.0, -4.0]])
    assert positive_work(tau, qd, dt) == pytest.approx(3.0 + 1.0)
    # a sine: integral over one period of max(sin^2, 0) = pi for tau = qd = sin on [0, 2 pi]
    t = np.linspace(0, 2 * np.pi, 200001)[:-1]
    s = np.sin(t)[:, None]
    assert positive_work(s, s, t[1] - t[0]) == pytest.approx(np.pi, rel=1e-6)
    assert positive_work(s, -s, t[1] - t[0]) == 0.0


def test_mirrored_qpos_mirrors_the_bodies(biped):
    m = biped.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    q = m.qpos0.copy()
    q[:3] = [0.1, 0.05, 0.8]
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    lo, hi = biped.angle_limit.T
    q[biped.leg_qpos] = rng.uniform(lo, hi)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    left = d.site_xpos[
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, biped.sole["left"].name)
    ].copy()
    d.qpos[:] = _mirror_qpos(biped, q)
    mujoco.mj_kinematics(m, d)
    right = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, biped.sole["right"].name)]
    np.testing.assert_allclose(right, left * [1, -1, 1], atol=1e-12)


def test_two_steps_walk(biped, reference):
    r = simulate(biped, reference, SimSettings(steps=2))
    assert not r.fell and r.steps_completed == 2
    assert r.advance == pytest.approx(reference.stride, abs=0.02)
    planned = float(io.read_npz(STEP)["cost"])
    for c in r.cost_per_step:
        assert abs(c / planned - 1.0) < 0.15
    # the stance sole lands where planned, to a few mm
    assert r.placement_error < 0.02


def test_a_sideways_push_is_held_by_the_stabiliser(biped, reference):
    """A 40 N sideways push on the pelvis: with eq. 20 the COM stays near its plan for the
    rest of the walk; with the stabiliser off it drifts off sideways (several cm)."""
    push = ModelErrors(push=(0.0, 40.0), push_time=0.9, push_duration=0.1)

    def late_error(gains):
        r = simulate(biped, reference, SimSettings(steps=6, errors=push, gains=gains))
        a = r.arrays
        err = np.linalg.norm(a["com"][:, :2] - a["com_ref"][:, :2], axis=1)
        return r, err[(a["time"] > 0.9) & (a["time"] < 1.6)].max(), err[a["time"] > 3.2].max()

    held, during, after = late_error(Gains())
    assert not held.fell and held.steps_completed == 6
    assert during > 0.01  # the push did move the robot off its plan
    _, _, drift = late_error(Gains(balance=False))
    assert after < 0.02 and drift > 2.0 * after


def test_a_robot_that_cannot_walk_is_reported_fallen(biped, reference):
    shove = ModelErrors(push=(0.0, 600.0), push_time=0.1, push_duration=0.3)
    r = simulate(biped, reference, SimSettings(steps=3, errors=shove))
    assert r.fell and 0.1 < r.fell_time < 2.4
    assert r.steps_completed == int(r.fell_time // reference.step_time)


def test_capture_point_obeys_the_lipm():
    z_c, stride, w, tf = 0.7, 0.3, 0.18, 0.8
    p = lipm_step(stride, w, tf, z_c, zmp=(0.025, 0.0), t=np.linspace(0, tf, 2001))
    omega = np.sqrt(9.81 / z_c)
    assert p.omega == pytest.approx(omega)
    x, xd, xdd = p.com[:, :2], p.com_vel[:, :2], p.com_acc[:, :2]
    np.testing.assert_allclose(xdd, omega**2 * (x - p.zmp), atol=1e-12)  # LIPM
    np.testing.assert_allclose(p.dcm, x + xd / omega, atol=1e-12)  # capture point
    # the derivatives are those of the COM path (finite differences)
    dt = p.t[1] - p.t[0]
    np.testing.assert_allclose(np.gradient(x, dt, axis=0)[1:-1], xd[1:-1], atol=1e-5)
    # periodic: the end state is the start state mirrored onto the next footprint (stride, -w)
    mirror = np.array([1.0, -1.0])
    np.testing.assert_allclose(x[-1], np.array([stride, -w]) + mirror * x[0], atol=1e-12)
    np.testing.assert_allclose(xd[-1], mirror * xd[0], atol=1e-12)
    np.testing.assert_allclose(p.dcm[-1], np.array([stride, -w]) + mirror * p.dcm[0], atol=1e-12)


def test_swing_path_ends_at_rest():
    s = np.linspace(0, 1, 1001)
    path = swing_path(0.3, 0.18, 0.06, s)
    np.testing.assert_allclose(path[0], [-0.3, -0.18, 0.0], atol=1e-15)
    np.testing.assert_allclose(path[-1], [0.3, -0.18, 0.0], atol=1e-15)
    assert path[:, 2].max() == pytest.approx(0.06, rel=1e-3)
    v = np.gradient(path, s, axis=0)
    assert np.abs(v[[0, -1]]).max() < 1e-2


def test_simulate_cli_missing_files(tmp_path):
    (tmp_path / "case").mkdir()
    exe = Path(sys.executable).parent / "jaxwalk"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "jaxwalk.cli"]
    for sub in ("simulate", "baseline"):
        p = subprocess.run(
            [*cmd, sub, str(tmp_path / "case")], capture_output=True, text=True, env=os.environ
        )
        assert p.returncode == 2
        assert "missing run.json" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([*cmd, "simulate", str(tmp_path / "nope")], capture_output=True, text=True)
    assert p.returncode == 2 and "no such case folder" in p.stderr


def test_balance_off_ignores_the_balance_gains(biped, reference):
    """With the balancer (eq. 20) off its gains change nothing, sample for sample; with it on,
    the same change of gains changes the commanded COM (the balancer acts)."""

    def walk(**gains):
        return simulate(biped, reference, SimSettings(steps=1, gains=Gains(**gains))).arrays

    strong = dict(k_p=4.0, k_c=8.0)
    a, b = walk(balance=False), walk(balance=False, **strong)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    on, on_strong = walk(), walk(**strong)
    assert np.abs(on["com_cmd"] - on_strong["com_cmd"]).max() > 1e-5


def test_bench_stabiliser_walks_each_setting_as_simulate_does(biped, reference, tmp_path):
    """Each setting's walks are those `simulate` gives with the same gains and seeds, and the
    table holds every setting with k_c > k_p, plus the stabiliser off, for each footstep
    correction asked for."""
    from test_cli_errors import write_case  # tests/ is on sys.path (rootdir conftest)

    from jaxwalk.bench import STABILISER_SEED, bench_stabiliser

    case = write_case(tmp_path / "case")
    res = bench_stabiliser(
        str(case),
        str(tmp_path),
        k_p=(1.0, 3.0),
        k_c=(2.0,),
        footstep_correction=(True, False),
        zmp_blend=(0.02,),
        trials=1,
        steps=2,
    )
    assert {r["gains"]["zmp_blend"] for r in res["settings"]} == {0.02}
    got = [
        (r["gains"]["footstep_correction"], r["gains"]["balance"], r["gains"]["k_p"])
        for r in res["settings"]
    ]
    assert got == [
        (True, False, Gains().k_p),
        (True, True, 1.0),  # (3, 2) has k_c < k_p: left out
        (False, False, Gains().k_p),
        (False, True, 1.0),
    ]
    assert res["plans"] == ["optimum"]  # no baseline_plan.npz in this folder
    for row in res["settings"]:
        g = Gains(**row["gains"])
        want = [
            simulate(biped, reference, SimSettings(steps=2, gains=g)).steps_completed,
            simulate(
                biped,
                reference,
                SimSettings(steps=2, gains=g, errors=DEFAULT_ERRORS, seed=STABILISER_SEED),
            ).steps_completed,
        ]
        assert row["plans"]["optimum"]["steps_completed"] == want
    assert (tmp_path / "stabiliser.json").is_file()
    table = (tmp_path / "stabiliser.md").read_text()
    assert "| on | off | off |" in table and "| off | 1 | 2 |" in table and "| 0.02 |" in table


def test_the_default_stabiliser_walks_the_paper_optimum(biped):
    """The certified paper optimum (tests/data/paper_optimum.npz, a copy of the 6.31 J step
    that results/paper held at commit b31ed81, start 127; the current run's best, start 106, is in
    the same minimum) walks 8 steps in the nominal model with the default gains; with the earlier
    (k_p, k_c) = (2, 6) and the earlier 30 ms ZMP blend its lateral sway grew until it fell after
    6 (bench stabiliser)."""
    plan = io.read_npz(Path(__file__).resolve().parent / "data" / "paper_optimum.npz")
    ref = Reference.from_plan(biped, plan, STRIDE, WIDTH)
    walked = simulate(biped, ref, SimSettings(steps=8))
    assert not walked.fell and walked.steps_completed == 8
    assert np.median(walked.cost_per_step) < 1.6 * float(plan["cost"])
    old = simulate(biped, ref, SimSettings(steps=8, gains=Gains(k_p=2.0, k_c=6.0, zmp_blend=0.03)))
    assert old.fell and old.steps_completed < 8


def test_the_command_line_picks_offscreen_gl_before_mujoco_is_imported():
    """MuJoCo chooses its GL backend at import; the command line imports it while building its
    parser, so MUJOCO_GL=egl must already be set by then (else no filmstrip)."""
    code = (
        "import os, sys\n"
        "os.environ.pop('MUJOCO_GL', None)\n"
        "from jaxwalk import cli\n"
        "try:\n"
        "    cli.main(['simulate', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('mujoco' in sys.modules, os.environ.get('MUJOCO_GL'))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported, gl = p.stdout.split()[-2:]
    assert imported == "False" or gl == "egl"


def test_footstep_correction_lands_the_feet_on_their_planned_footprints(biped, reference):
    """With the default model errors each landing misses by a few mm; planned from where the
    stance foot really stands the misses add up (about 4 cm after 6 steps here, measured with
    the earlier 30 ms ZMP blend). Steered onto the planned footprints (the default), both soles
    end within 2 cm of theirs."""
    m = control_model(biped)
    d = mujoco.MjData(m)
    steps = 6

    def miss(correct: bool) -> float:
        r = simulate(
            biped,
            reference,
            SimSettings(
                steps=steps,
                errors=DEFAULT_ERRORS,
                seed=1000,
                gains=Gains(footstep_correction=correct),
            ),
        )
        assert not r.fell and r.steps_completed == steps
        d.qpos[:] = r.arrays["qpos"][-1]
        mujoco.mj_kinematics(m, d)
        stance, swing = ("left", "right") if (steps - 1) % 2 == 0 else ("right", "left")
        return max(
            np.linalg.norm(d.site_xpos[_site_of(m, side)][:2] - reference.offset(k)[:2])
            for side, k in ((stance, steps - 1), (swing, steps))
        )

    steered, planned_from_stance = miss(True), miss(False)
    assert steered < 0.02
    assert planned_from_stance > 2.0 * steered


def test_the_walk_video_is_a_real_time_gif(tmp_path):
    """render_video: one frame per 1/fps s of the walk, a GIF that loops at that rate. In a
    child process, where MUJOCO_GL=egl is set before mujoco is imported; skipped where the
    machine has no offscreen GL."""
    code = (
        "import os, sys\n"
        "os.environ['MUJOCO_GL'] = 'egl'\n"
        "import numpy as np\n"
        "from jaxwalk import io\n"
        "from jaxwalk.robot import load_robot\n"
        "from jaxwalk.simulate import render_video\n"
        f"plan = io.read_npz({str(STEP)!r})\n"
        "try:\n"
        f"    render_video(load_robot('biped12'), plan['qpos'], plan['t'], {str(tmp_path)!r} + "
        "'/w.gif', fps=10.0, size=(80, 60))\n"
        "except RuntimeError as e:\n"
        "    print('no offscreen GL:', e)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    if "no offscreen GL" in p.stdout:
        pytest.skip(p.stdout.strip())
    from PIL import Image

    t_end = float(io.read_npz(STEP)["t"][-1])
    with Image.open(tmp_path / "w.gif") as gif:
        assert gif.n_frames == int(np.floor(t_end * 10.0 + 1e-9)) + 1
        assert gif.size == (80, 60) and gif.info["duration"] == 100 and gif.info["loop"] == 0
