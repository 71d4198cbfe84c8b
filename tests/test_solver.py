"""Tests of the augmented-Lagrangian solver on problems with known constrained optima, including
degenerate ones (dependent active constraints, as the walking NLP had before its rows were
deduplicated)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk.solver import Result, Settings, dense_model, merit, minimize

F64 = jnp.float64


@pytest.fixture(autouse=True)
def _x64():
    """Run every test of this module in float64 without changing the global default."""
    with jax.enable_x64(True):
        yield


def _empty(x):
    return jnp.zeros((0,), x.dtype)


class Problem(NamedTuple):
    name: str
    fun: Callable  # fun(x, args) -> (f, c_eq, c_in)
    x0s: np.ndarray  # (n_starts, n)
    x_star: np.ndarray
    f_star: float
    lam_eq: np.ndarray | None  # known multipliers (None: not checked)
    lam_in: np.ndarray | None
    args: Any = None
    x_tol: float = 1e-3


# ---------------------------------------------------------------- Hock-Schittkowski


def hs6(x, args):
    f = (1.0 - x[0]) ** 2
    return f, jnp.array([10.0 * (x[1] - x[0] ** 2)]), _empty(x)


def hs7(x, args):
    f = jnp.log1p(x[0] ** 2) - x[1]
    return f, jnp.array([(1.0 + x[0] ** 2) ** 2 + x[1] ** 2 - 4.0]), _empty(x)


def hs21(x, args):
    f = 0.01 * x[0] ** 2 + x[1] ** 2 - 100.0
    c_in = jnp.array(
        [-(10.0 * x[0] - x[1] - 10.0), 2.0 - x[0], x[0] - 50.0, -50.0 - x[1], x[1] - 50.0]
    )
    return f, _empty(x), c_in


def hs35(x, args):
    x1, x2, x3 = x
    f = 9 - 8 * x1 - 6 * x2 - 4 * x3 + 2 * x1**2 + 2 * x2**2 + x3**2 + 2 * x1 * x2 + 2 * x1 * x3
    c_in = jnp.concatenate([jnp.array([x1 + x2 + 2 * x3 - 3.0]), -x])
    return f, _empty(x), c_in


def hs71(x, args):
    x1, x2, x3, x4 = x
    f = x1 * x4 * (x1 + x2 + x3) + x3
    c_eq = jnp.array([jnp.sum(x**2) - 40.0])
    c_in = jnp.concatenate([jnp.array([25.0 - x1 * x2 * x3 * x4]), 1.0 - x, x - 5.0])
    return f, c_eq, c_in


# ---------------------------------------------------------------- convex QP (closed form)


def _make_qp(seed: int = 0, n: int = 8, m: int = 6, n_active: int = 3):
    """QP 0.5 x'Qx + q'x s.t. A x <= b, built from a chosen KKT point."""
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n, n))
    q_mat = r @ r.T / n + np.eye(n)
    a_mat = rng.standard_normal((m, n))
    x_star = rng.standard_normal(n)
    lam = np.zeros(m)
    lam[:n_active] = rng.uniform(0.5, 2.0, n_active)
    q_vec = -q_mat @ x_star - a_mat.T @ lam
    b = a_mat @ x_star
    b[n_active:] += rng.uniform(0.5, 1.5, m - n_active)  # inactive: strict slack
    f_star = 0.5 * x_star @ q_mat @ x_star + q_vec @ x_star

    def qp(x, args):
        qj, qv, aj, bj = (jnp.asarray(v, x.dtype) for v in (q_mat, q_vec, a_mat, b))
        return 0.5 * x @ (qj @ x) + qv @ x, _empty(x), aj @ x - bj

    return qp, x_star, f_star, lam


# ---------------------------------------------------------------- Rosenbrock in the unit disk


def rosen_disk(x, args):
    f = (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2
    return f, _empty(x), jnp.array([x[0] ** 2 + x[1] ** 2 - 1.0])


def _rosen_disk_solution():
    """Optimum on the unit circle (the unconstrained minimiser (1,1) is outside)."""

    def r(th):
        c, s = np.cos(th), np.sin(th)
        return (1 - c) ** 2 + 100 * (s - c**2) ** 2

    th = np.linspace(0.0, np.pi / 2, 200001)
    th0 = th[np.argmin(r(th))]
    lo, hi = th0 - 1e-4, th0 + 1e-4
    g = (np.sqrt(5) - 1) / 2
    for _ in range(200):  # golden section
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if r(a) < r(b):
            hi = b
        else:
            lo = a
    th0 = 0.5 * (lo + hi)
    x = np.array([np.cos(th0), np.sin(th0)])
    grad_f = np.array([-2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2), 200 * (x[1] - x[0] ** 2)])
    lam = -grad_f @ (2 * x) / (4 * x @ x)  # grad f + lam * 2x = 0
    return x, float(r(th0)), lam


# ---------------------------------------------- projection onto a box and a hyperplane


def _make_projection(seed: int = 1, n: int = 60):
    """min 0.5|x-p|^2 s.t. sum(x) = s, l <= x <= u: x = clip(p - nu, l, u)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(0.0, 2.0, n)
    lo = -np.ones(n)
    up = np.ones(n)
    target = 5.0
    a, b = -10.0, 10.0
    for _ in range(200):  # bisection on nu: sum(clip(p - nu)) is decreasing
        nu = 0.5 * (a + b)
        if np.clip(p - nu, lo, up).sum() > target:
            a = nu
        else:
            b = nu
    nu = 0.5 * (a + b)
    x_star = np.clip(p - nu, lo, up)
    lam_up = np.maximum(0.0, p - nu - up)  # c = x - u
    lam_lo = np.maximum(0.0, lo - p + nu)  # c = l - x
    f_star = 0.5 * np.sum((x_star - p) ** 2)

    def proj(x, args):
        pj, lj, uj = (jnp.asarray(v, x.dtype) for v in (p, lo, up))
        f = 0.5 * jnp.sum((x - pj) ** 2)
        return f, jnp.array([jnp.sum(x) - target]), jnp.concatenate([lj - x, x - uj])

    return proj, x_star, f_star, np.array([nu]), np.concatenate([lam_lo, lam_up])


def _problems() -> list[Problem]:
    rng = np.random.default_rng(42)
    qp, qx, qf, qlam = _make_qp()
    rx, rf, rlam = _rosen_disk_solution()
    pr, px, pf, plam_eq, plam_in = _make_projection()
    hs71_x = np.array([1.0, 4.7429994, 3.8211503, 1.3794082])
    return [
        Problem(
            "hs6",
            hs6,
            np.array([[-1.2, 1.0], [0.5, 0.5], [2.0, -1.0]]),
            np.array([1.0, 1.0]),
            0.0,
            np.array([0.0]),
            None,
        ),
        Problem(
            "hs7",
            hs7,
            np.array([[2.0, 2.0], [-1.0, 1.0], [0.5, 3.0]]),
            np.array([0.0, np.sqrt(3.0)]),
            -np.sqrt(3.0),
            np.array([1.0 / (2.0 * np.sqrt(3.0))]),
            None,
        ),
        Problem(
            "hs21",
            hs21,
            np.array([[-1.0, -1.0], [10.0, 5.0], [3.0, -2.0]]),
            np.array([2.0, 0.0]),
            -99.96,
            None,
            np.array([0.0, 0.04, 0.0, 0.0, 0.0]),
        ),
        Problem(
            "hs35",
            hs35,
            np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [2.0, 1.0, 1.0]]),
            np.array([4.0 / 3.0, 7.0 / 9.0, 4.0 / 9.0]),
            1.0 / 9.0,
            None,
            np.array([2.0 / 9.0, 0.0, 0.0, 0.0]),
        ),
        Problem(
            "hs71",
            hs71,
            np.array([[1.0, 5.0, 5.0, 1.0], [2.0, 4.0, 4.0, 2.0], [1.5, 4.5, 3.5, 1.5]]),
            hs71_x,
            17.0140173,
            None,
            None,
        ),
        Problem("qp", qp, rng.standard_normal((3, qx.size)) * 2.0, qx, qf, None, qlam),
        Problem(
            "rosen_disk",
            rosen_disk,
            np.array([[-1.2, 1.0], [0.0, 0.0], [0.5, -0.8]]),
            rx,
            rf,
            None,
            np.array([rlam]),
        ),
        Problem("projection", pr, rng.uniform(-3.0, 3.0, (3, px.size)), px, pf, plam_eq, plam_in),
    ]


def dependent_rows(x, args):
    """Two active rows that are the same constraint (2 x the other): LICQ fails, MFCQ holds, the
    multipliers are not unique (lam_1 + 2 lam_2 = 3); the optimum is (0.5, 0.5)."""
    f = (x[0] - 2.0) ** 2 + (x[1] - 2.0) ** 2
    return f, _empty(x), jnp.array([x[0] + x[1] - 1.0, 2.0 * x[0] + 2.0 * x[1] - 2.0])


def nearly_dependent(x, args):
    """Active rows 1e-6 apart in direction, scaled by 1e3 (as stiff as a ZMP row): the optimum
    is the projection of (2, 2) onto the second line; the first row is inactive by ~5e-7."""
    eps = 1e-6
    f = (x[0] - 2.0) ** 2 + (x[1] - 2.0) ** 2
    c = jnp.array([x[0] + x[1] - 1.0, x[0] + (1.0 + eps) * x[1] - 1.0])
    return f, _empty(x), 1e3 * c


def _nearly_dependent_solution():
    a = np.array([1.0, 1.0 + 1e-6])
    p = np.array([2.0, 2.0])
    x = p - (a @ p - 1.0) / (a @ a) * a
    return x, float(np.sum((x - p) ** 2))


PROBLEMS = _problems()
_nx, _nf = _nearly_dependent_solution()
DEGENERATE = [
    Problem(
        "dependent_rows",
        dependent_rows,
        np.array([[0.0, 0.0], [3.0, -1.0], [-2.0, 4.0]]),
        np.array([0.5, 0.5]),
        4.5,
        None,
        None,
    ),
    Problem(
        "nearly_dependent_stiff",
        nearly_dependent,
        np.array([[0.0, 0.0], [3.0, -1.0], [-2.0, 4.0]]),
        _nx,
        _nf,
        None,
        None,
    ),
]
SETTINGS = Settings(max_evals=300, max_outer=40, max_inner=100, stat_tol=1e-6, feas_tol=1e-6)


def _model(prob: Problem):
    return dense_model(lambda x: prob.fun(x, prob.args))


def _solve_batch(prob: Problem, settings: Settings, dtype=F64) -> Result:
    x0s = jnp.asarray(prob.x0s, dtype)
    model = _model(prob)
    return jax.jit(jax.vmap(lambda x0: minimize(model, x0, settings)))(x0s)


@pytest.mark.parametrize("model_tol", [0.0, 1e-3], ids=["all_newton", "early_newton"])
@pytest.mark.parametrize("prob", PROBLEMS + DEGENERATE, ids=[p.name for p in PROBLEMS + DEGENERATE])
def test_known_optimum(prob: Problem, model_tol):
    _check_optimum(prob, _solve_batch(prob, SETTINGS._replace(model_tol=model_tol)))


SQP = SETTINGS._replace(model_tol=1e-3, sqp_rounds=3, penalty_init=10.0)


@pytest.mark.parametrize("prob", PROBLEMS + DEGENERATE, ids=[p.name for p in PROBLEMS + DEGENERATE])
def test_sqp_steps_reach_the_known_optimum(prob: Problem):
    """The opt-in SQP steps (`Settings.sqp_rounds`: the QP's multipliers at every step, a fixed
    penalty) certify the same optima and multipliers, the degenerate ones included."""
    _check_optimum(prob, _solve_batch(prob, SQP))


def _check_optimum(prob: Problem, res: Result):
    n_starts = prob.x0s.shape[0]
    assert res.x.shape == prob.x0s.shape
    for i in range(n_starts):
        msg = f"{prob.name} start {i}: {jax.tree.map(lambda a, i=i: a[i], res)}"
        assert bool(res.converged[i]), msg
        assert not bool(res.failed[i]), msg
        assert float(res.max_violation[i]) <= SETTINGS.feas_tol, msg
        assert float(res.stationarity[i]) <= SETTINGS.stat_tol, msg
        assert float(res.complementarity[i]) <= SETTINGS.comp_tol, msg
        np.testing.assert_allclose(res.x[i], prob.x_star, atol=prob.x_tol, err_msg=msg)
        np.testing.assert_allclose(float(res.f[i]), prob.f_star, atol=1e-4, rtol=1e-6, err_msg=msg)
        if prob.lam_eq is not None:
            np.testing.assert_allclose(res.lam_eq[i], prob.lam_eq, atol=1e-3, err_msg=msg)
        if prob.lam_in is not None:
            np.testing.assert_allclose(res.lam_in[i], prob.lam_in, atol=1e-3, err_msg=msg)
        assert int(res.n_evals[i]) > 0
        assert int(res.n_outer[i]) >= 1


def test_dependent_rows_multipliers_balance():
    """With dependent rows the multipliers are not unique, but any that the solver returns must
    balance the gradient: lam_1 + 2 lam_2 = 3, both >= 0."""
    res = _solve_batch(DEGENERATE[0], SETTINGS)
    lam = np.asarray(res.lam_in)
    assert np.all(lam >= 0)
    np.testing.assert_allclose(lam[:, 0] + 2 * lam[:, 1], 3.0, atol=1e-4)


def test_merit_formula():
    f = jnp.asarray(1.5)
    c_eq = jnp.array([0.3, -0.2])
    c_in = jnp.array([-1.0, 0.5, 0.0])
    lam_eq = jnp.array([1.0, 2.0])
    lam_in = jnp.array([3.0, 0.0, 1.0])
    mu = 10.0
    ref = (
        1.5
        + (0.3 - 0.4)
        + 5.0 * (0.09 + 0.04)
        + ((max(0.0, 3.0 - 10.0) ** 2 - 9.0) + (5.0**2 - 0.0) + (1.0 - 1.0)) / 20.0
    )
    psi, w_eq, w_in = merit(f, c_eq, c_in, lam_eq, lam_in, mu)
    np.testing.assert_allclose(float(psi), ref, rtol=1e-12)
    # the weights are the gradient with respect to the constraints: the multiplier update
    g_eq, g_in = jax.grad(lambda a, b: merit(f, a, b, lam_eq, lam_in, mu)[0], (0, 1))(c_eq, c_in)
    np.testing.assert_allclose(g_eq, w_eq, rtol=1e-12)
    np.testing.assert_allclose(g_in, w_in, rtol=1e-12)
    np.testing.assert_allclose(w_in, jnp.maximum(0.0, lam_in + mu * c_in), rtol=1e-12)


def _poisoned_hs71(x, mode):
    """hs71 (mode 0), NaN everywhere (mode 1), unbounded below -> x diverges (mode 2)."""
    f, c_eq, c_in = hs71(x, None)
    f = jnp.where(mode == 1, jnp.nan, jnp.where(mode == 2, -jnp.sum(x), f))
    keep = mode != 2
    return f, jnp.where(keep, c_eq, 0.0), jnp.where(keep, c_in, -1.0)


def _nan_region_hs71(x, args):
    # undefined (NaN) for x4 > 3, a region the steps must back away from
    f, c_eq, c_in = hs71(x, None)
    return jnp.where(x[3] > 3.0, jnp.nan, f), c_eq, c_in


def test_nan_start_is_isolated():
    x0s = jnp.asarray(
        [[1.0, 5.0, 5.0, 1.0], [2.0, 4.0, 4.0, 2.0], [1.5, 4.5, 3.5, 1.5], [1.0, 2.0, 3.0, 4.0]],
        F64,
    )
    mode = jnp.array([0, 1, 0, 2])
    s = SETTINGS._replace(x_max=1e6)

    def one(x0, p):
        return minimize(dense_model(lambda x: _poisoned_hs71(x, p)), x0, s)

    batch = jax.jit(jax.vmap(one))(x0s, mode)
    # NaN at the start: failed and frozen at x0
    assert bool(batch.failed[1]) and not bool(batch.converged[1])
    np.testing.assert_array_equal(batch.x[1], x0s[1])
    # divergence mid-run: failed, frozen at its last finite (not yet diverged) iterate
    assert bool(batch.failed[3]) and not bool(batch.converged[3])
    assert np.all(np.isfinite(np.asarray(batch.x[3])))
    assert float(jnp.max(jnp.abs(batch.x[3]))) <= s.x_max
    assert int(batch.n_inner[3]) > 0
    # the healthy starts give exactly what they give when solved alone
    solo = jax.jit(one)
    for i in (0, 2):
        alone = solo(x0s[i], mode[i])
        assert bool(batch.converged[i]) and bool(alone.converged)
        assert not bool(batch.failed[i])
        for name in ("x", "f", "lam_eq", "lam_in", "penalty"):
            np.testing.assert_allclose(
                getattr(batch, name)[i], getattr(alone, name), rtol=1e-8, atol=1e-10, err_msg=name
            )
        for name in ("n_evals", "n_inner", "n_outer"):
            assert int(getattr(batch, name)[i]) == int(getattr(alone, name)), name
        assert np.all(np.isfinite(np.asarray(batch.lam_in[i])))
        np.testing.assert_allclose(batch.x[i], PROBLEMS[4].x_star, atol=1e-3)


def test_nan_region_is_avoided():
    x0 = jnp.asarray([1.0, 5.0, 5.0, 1.0], F64)
    model = dense_model(lambda x: _nan_region_hs71(x, None))
    res = jax.jit(lambda x0: minimize(model, x0, SETTINGS))(x0)
    assert bool(res.converged) and not bool(res.failed)
    np.testing.assert_allclose(res.x, PROBLEMS[4].x_star, atol=1e-3)


def _infeasible(x, args):
    return jnp.sum(x**2), _empty(x), jnp.concatenate([x + 1.0, 1.0 - x])


def test_infeasible_not_converged():
    s = Settings(max_evals=200, max_outer=15, max_inner=50)
    x0s = jnp.asarray([[0.3], [-2.0], [5.0]], F64)
    model = dense_model(lambda x: _infeasible(x, None))
    res = jax.jit(jax.vmap(lambda x0: minimize(model, x0, s)))(x0s)
    assert not np.any(np.asarray(res.converged))
    assert np.all(np.asarray(res.max_violation) > 0.5)
    assert np.all(np.isfinite(np.asarray(res.x)))


def _unbounded(x, args):
    return -jnp.sum(x), _empty(x), _empty(x)


def test_unbounded_fails():
    s = Settings(max_evals=500, max_outer=5, max_inner=200, x_max=1e6)
    model = dense_model(lambda x: _unbounded(x, None))
    res = jax.jit(lambda x0: minimize(model, x0, s))(jnp.zeros(3, F64))
    assert bool(res.failed) and not bool(res.converged)
    assert np.all(np.isfinite(np.asarray(res.x)))


def test_unconstrained_rosenbrock():
    def rosen(x):
        return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2), _empty(x), _empty(x)

    res = jax.jit(lambda x0: minimize(dense_model(rosen), x0, SETTINGS))(jnp.zeros(5, F64))
    assert bool(res.converged)
    np.testing.assert_allclose(res.x, np.ones(5), atol=1e-4)


def test_budget_ends_uncertified():
    model = _model(PROBLEMS[4])
    s = SETTINGS._replace(max_evals=7)
    res = jax.jit(lambda x0: minimize(model, x0, s))(jnp.asarray([1.0, 5.0, 5.0, 1.0], F64))
    assert int(res.n_evals) == 7 and not bool(res.converged) and not bool(res.failed)
    assert np.all(np.isfinite(np.asarray(res.x)))


def test_resumable_solve_in_chunks_equals_one_solve():
    """init / resume / result in chunks of evaluations give minimize's answer."""
    from jaxwalk.solver import init, result, resume

    def fun(x):
        return ((1 - x[0]) ** 2, jnp.array([10 * (x[1] - x[0] ** 2)]), jnp.zeros((0,)))

    model = dense_model(fun)
    s = Settings(max_evals=300, max_outer=20, max_inner=50, feas_tol=1e-8, stat_tol=1e-8)
    x0 = jnp.array([[-1.2, 1.0], [0.5, 0.5]])
    whole = jax.vmap(lambda x: minimize(model, x, s))(x0)
    state = jax.vmap(lambda x: init(model, x, s))(x0)
    step = jax.jit(jax.vmap(lambda st, u: resume(model, st, u, s), in_axes=(0, None)))
    until = 0
    for _ in range(1000):
        until += 7
        state = step(state, until)
        if bool(jnp.all(state.done)):
            break
    chunked = result(state)
    np.testing.assert_array_equal(np.asarray(chunked.x), np.asarray(whole.x))
    np.testing.assert_array_equal(np.asarray(chunked.n_evals), np.asarray(whole.n_evals))
    assert bool(jnp.all(chunked.converged))


def test_penalty_grows_until_complementarity_is_met():
    """min x^2 s.t. 1 - x <= 0 (x* = 1, lam* = 2) with a loose feasibility tolerance and a tight
    complementarity one. The AL iterate x = (lam + mu) / (2 + mu) is within feas_tol from the
    first update, long before lam * |c| is small; if the penalty stopped growing there (at
    feas_tol) the multiplier would creep to 2 by a factor 2 / (2 + mu) = 0.98 per update and the
    outer budget would end first (the walking NLP's starts stalled this way at mu = 100). It must
    grow until the complementarity-aware violation meets comp_tol too."""

    def fun(x):
        return x[0] ** 2, jnp.zeros((0,), x.dtype), jnp.array([1.0 - x[0]])

    s = Settings(
        max_evals=400, max_outer=40, feas_tol=0.99, stat_tol=1e-6, comp_tol=1e-6, penalty_init=0.05
    )
    res = jax.jit(lambda x0: minimize(dense_model(fun), x0, s))(jnp.asarray([3.0], F64))
    assert bool(res.converged)
    assert float(res.x[0]) == pytest.approx(1.0, abs=1e-5)
    assert float(res.lam_in[0]) == pytest.approx(2.0, abs=1e-4)


@pytest.mark.parametrize("prob", PROBLEMS + DEGENERATE, ids=[p.name for p in PROBLEMS + DEGENERATE])
def test_early_newton_minimises_the_model_as_all_iterations_do(prob: Problem):
    """model_step ending its Newton iterations early reaches the model's minimum of all of them:
    the model values agree to 1e-6 of the decrease at the first linearisation of every start."""
    from jaxwalk.solver import model_step, model_value

    model = _model(prob)

    def both(x0):
        lin = model.linearize(jnp.asarray(x0, F64))
        b = 1e-2 * jnp.eye(x0.shape[0], dtype=F64)
        lam_eq, lam_in = jnp.zeros_like(lin.c_eq), jnp.zeros_like(lin.c_in)
        mu = jnp.asarray(10.0, F64)
        args = (model, lin, b, lam_eq, lam_in, mu, jnp.asarray(1e-4, F64), 5)
        (p_all, pred_all), (p_early, pred_early) = (model_step(*args, tol) for tol in (0.0, 1e-3))
        m = [model_value(model, lin, p, b, lam_eq, lam_in, mu) for p in (p_all, p_early)]
        return pred_all, pred_early, m[0], m[1]

    pred_all, pred_early, m_all, m_early = jax.jit(jax.vmap(both))(jnp.asarray(prob.x0s, F64))
    scale = np.maximum(np.abs(np.asarray(pred_all)), 1e-12)
    assert np.all(np.asarray(pred_all) >= 0) and np.all(np.asarray(pred_early) >= 0)
    assert np.all(np.abs(np.asarray(m_early) - np.asarray(m_all)) <= 1e-6 * scale + 1e-12)


def test_the_newton_bench_table_shows_each_value_against_the_first():
    from jaxwalk.bench import _newton_markdown

    v = {"wall_s": 100.0, "solve_s": 80.0, "compile_s": 9.5, "solve_ms_per_linearisation": 12.5,
         "n_converged": 3, "best_certified_J": 6.4123, "median_certified_J": 6.4505,
         "evaluations_used": 2000, "runs_repeat_each_other": True}  # fmt: skip
    res = {"starts": 4, "config": "sweeps/paper.toml", "pool": 4, "cores": 2, "repeats": 2,
           "medians": {"0": {**v, "solve_speedup": 1.0, "per_linearisation_speedup": 1.0},
                       "0.001": {**v, "best_certified_J": None, "median_certified_J": None,
                                 "n_converged": 0, "runs_repeat_each_other": False,
                                 "solve_speedup": 1.25, "per_linearisation_speedup": 1.2}},
           "runs": [{"model_tol": 1e-3, "repeat": 2, "wall_s": 90.0, "solve_s": 64.0,
                     "compile_s": 9.5, "n_converged": 0}]}  # fmt: skip
    md = _newton_markdown(res)
    assert "| 0 | 3/4 | 6.4123 | 6.4505 | 2000 | 80 | 12.50 | 1.00x | 1.00x | yes |" in md
    assert "| 0.001 | 0/4 | - | - | 2000 | 80 | 12.50 | 1.25x | 1.20x | no |" in md
    assert "| 0.001 | 2 | 90 | 64 | 9.5 | 0/4 |" in md


def _two_minima(x, args):
    """(x + 2)^2 on |x| >= 1: the global minimum x = -2 (f 0, nothing active) and a local one on
    the constraint at x = 1 (f 9, lam 3: f' = 6 = lam * 2)."""
    return (x[0] + 2.0) ** 2, _empty(x), jnp.array([1.0 - x[0] ** 2])


def test_warm_start_stays_at_a_minimum_that_a_cold_start_leaves():
    """Started at the local minimum x = 1 with no multipliers, the first inner problems (cost and
    a small penalty) run off to the global one; with the minimum's own multipliers the solver
    certifies it where it stands, at the first multiplier update (the second linearisation: the
    first takes the start as it is)."""
    model = dense_model(lambda x: _two_minima(x, None))
    s = SETTINGS._replace(penalty_init=0.1)
    x0 = jnp.array([1.0], F64)
    cold = jax.jit(lambda x: minimize(model, x, s))(x0)
    assert bool(cold.converged) and abs(float(cold.x[0]) + 2.0) < 1e-3, cold
    warm = jax.jit(lambda x: minimize(model, x, s, (_empty(x), jnp.array([3.0], F64), 10.0)))(x0)
    assert bool(warm.converged), warm
    assert float(warm.x[0]) == 1.0 and float(warm.f) == 9.0, warm
    assert int(warm.n_outer) == 0 and int(warm.n_evals) == 2, warm
    np.testing.assert_allclose(np.asarray(warm.lam_in), [3.0], rtol=1e-12)


@pytest.mark.parametrize(
    "prob", [p for p in PROBLEMS if p.lam_in is not None or p.lam_eq is not None],
    ids=lambda p: p.name,
)  # fmt: skip
def test_warm_start_near_a_known_optimum_polishes_it_in_place(prob: Problem):
    """From 1e-4 off a known optimum, with its multipliers off by 1e-3 relative and a moderate
    penalty, the solver certifies the same optimum, within a few outer updates (the inner
    tolerance still falls from its first value, by 10 per update, to the certificate's)."""
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(prob.x_star + 1e-4 * rng.standard_normal(prob.x_star.shape), F64)
    m_eq, m_in = (np.shape(a)[0] for a in prob.fun(x0, prob.args)[1:])
    lam_eq = np.zeros(m_eq) if prob.lam_eq is None else prob.lam_eq * (1 + 1e-3)
    lam_in = np.zeros(m_in) if prob.lam_in is None else prob.lam_in * (1 + 1e-3)
    model = _model(prob)
    mult = (jnp.asarray(lam_eq, F64), jnp.asarray(lam_in, F64), 100.0)
    warm = jax.jit(lambda x: minimize(model, x, SETTINGS, mult))(x0)
    assert bool(warm.converged), warm
    np.testing.assert_allclose(np.asarray(warm.x), prob.x_star, atol=prob.x_tol)
    np.testing.assert_allclose(float(warm.f), prob.f_star, atol=1e-4, rtol=1e-6)
    assert int(warm.n_evals) <= 25 and int(warm.n_outer) <= 8, warm
