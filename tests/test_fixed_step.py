"""Fixed-configuration steps (the paper's IV-B): config, parameterisation, guesses, refusals.

The NLP of a fixed step (rank, derivatives, structured products) is checked with the periodic
one in test_problem.py (`fixed_case`).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_problem import fixed_case

from jaxwalk import problem as P
from jaxwalk import search, spline
from jaxwalk.config import BoundaryState, CaseConfig, ConfigError, load_sweep
from jaxwalk.search import prepare

START = """\
n_ctrl = 8
n_via = 16
periodic = false

[[case]]
name = "start"
[case.start_state]
swing_x = 0.0
[case.end_state]
q = [0.02, 0.05, -0.3, 0.6, -0.3, -0.05, 0.02, 0.05, -0.5, 0.5, 0.0, -0.05]
qd = [0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
swing_x = 0.3
"""


def sweep(tmp_path, text):
    path = tmp_path / "fixed.toml"
    path.write_text(text)
    return path


def test_a_sweep_file_gives_the_boundary_states(tmp_path):
    (case,) = load_sweep(sweep(tmp_path, START))
    assert not case.periodic
    assert case.start_state == BoundaryState(swing_x=0.0)
    assert case.end_state.q[2] == -0.3 and case.end_state.qd[0] == 0.1
    assert case.end_state.qdd == (0.0,) * 12
    assert case.swing_x() == (0.0, 0.3)
    again = CaseConfig.from_dict(case.to_dict())
    assert again == case
    assert case.to_dict()["start_state"]["q"] is None  # free angles, as run.json says it


def test_a_periodic_case_has_no_boundary_states():
    case = CaseConfig(name="p")
    assert "start_state" not in case.to_dict() and "end_state" not in case.to_dict()
    assert case.swing_x() == (-0.30, 0.30)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            START.replace("periodic = false", "periodic = true"),
            "case 'start': key 'start_state' belongs to a fixed-configuration step",
        ),
        (
            START.replace("q = [0.02, 0.05, ", "q = [0.05, "),
            "case 'start': key 'end_state.q' must have 12 entries",
        ),
        (START.replace("swing_x = 0.0", "swing_x = 'x'"), "key 'start_state.swing_x' must be"),
        (START.replace("swing_x = 0.0", "swing = 0.0"), "unknown key 'start_state.swing'"),
    ],
)
def test_bad_boundary_states_name_their_key(tmp_path, text, message):
    path = sweep(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_sweep(path)
    assert str(e.value).startswith(str(path)) and message in str(e.value)


def test_given_angles_that_miss_the_footprint_are_refused_before_anything_compiles(tmp_path):
    (case,) = load_sweep(sweep(tmp_path, START))
    with pytest.raises(ConfigError) as e:
        prepare(case, tmp_path / "fixed.toml")
    msg = str(e.value)
    assert "case 'start': key 'end_state.q' violates swing_position by" in msg
    assert "no decision variable can change it" in msg


@pytest.mark.parametrize("kind", ["free_ends", "given_end"])
def test_every_decision_vector_keeps_the_given_boundary_states(biped, kind):
    prob = P.make_problem(biped, fixed_case(kind))
    x = np.random.default_rng(0).standard_normal((3, prob.n_free))
    ctrl = prob.ctrl(x)
    np.testing.assert_allclose(prob.x_of(ctrl), x, atol=1e-12)
    q, qd, qdd = spline.evaluate(ctrl, spline.basis(prob.n_ctrl, [0.0, prob.case.step_time], 0.8))
    for b, st in enumerate((prob.case.start_state, prob.case.end_state)):
        np.testing.assert_allclose(qd[:, b], np.broadcast_to(st.qd, (3, 12)), atol=1e-12)
        np.testing.assert_allclose(qdd[:, b], np.broadcast_to(st.qdd, (3, 12)), atol=1e-12)
        if st.q is not None:
            np.testing.assert_allclose(q[:, b], np.broadcast_to(st.q, (3, 12)), atol=1e-12)
    # the linear part is what transposes act on: ctrl(x) - ctrl(0) = ctrl_linear(x)
    np.testing.assert_allclose(
        ctrl - prob.ctrl(np.zeros((3, prob.n_free))), prob.ctrl_linear(x), atol=1e-12
    )


def test_fixed_guesses_stand_on_their_footprints(biped):
    """Free boundary angles come from IK: the swing sole flat on its footprint; given ones are
    kept exactly; starts differ (their random poses and mid-step excursions)."""
    case = dataclasses.replace(fixed_case("free_ends"), n_starts=3)
    prob = P.make_problem(biped, case)
    for strategy in ("arc", "line"):  # the search's programs (test_problem's arc points too)
        ctrl, n_ok = search.initial_guesses(prob, jax.random.PRNGKey(0), 3, strategy, "float64")
        assert int(n_ok) == 3
        ev = P.evaluate(prob, ctrl, prob.via_basis)
        g = P.groups(prob, ev)
        assert float(jnp.abs(g["swing_position"]).max()) < 1e-4
        assert float(jnp.abs(g["swing_orientation"]).max()) < 1e-4
        assert float(jnp.abs(ctrl[0] - ctrl[1]).max()) > 1e-3


def test_startstop_writes_the_steps_into_and_out_of_a_periodic_gait(tmp_path):
    from pathlib import Path

    from jaxwalk import io
    from jaxwalk.cli import main

    case_dir = Path(__file__).parent / "data" / "cases" / "paper"  # a paper best (start 106)
    out = tmp_path / "startstop.toml"
    assert main(["startstop", str(case_dir), "--out", str(out)]) == 0
    start, stop = load_sweep(out)
    assert (start.name, stop.name) == ("paper_start", "paper_stop")
    assert start.swing_x() == (0.0, 0.30) and stop.swing_x() == (-0.30, 0.0)
    assert start.start_state == stop.end_state == BoundaryState(swing_x=0.0)  # standing, free
    ctrl = io.read_npz(case_dir / "best.npz", ("ctrl",))["ctrl"]
    q, qd, qdd = spline.evaluate_at(jnp.asarray(ctrl), [0.0, 0.8], 0.8)
    for k, st in ((1, start.end_state), (0, stop.start_state)):
        for got, want in zip((st.q, st.qd, st.qdd), (q, qd, qdd), strict=True):
            np.testing.assert_allclose(got, want[k], rtol=1e-12, atol=1e-9)
    assert not (tmp_path / "startstop.toml.check").exists()


def test_simulate_refuses_a_fixed_step(tmp_path, capsys):
    from fakes import run_record

    from jaxwalk import io
    from jaxwalk.cli import main

    case = tmp_path / "fixed"
    case.mkdir()
    run = run_record()
    run["config"] = fixed_case("free_ends").to_dict()
    io.write_json(case / "run.json", run)
    io.write_npz(case / "best.npz", **{k: np.zeros(3) for k in io.BEST_KEYS})
    assert main(["simulate", str(case), "--steps", "1", "--trials", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "key 'config.periodic' is false" in err[0]
