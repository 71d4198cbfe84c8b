"""Cost and constraint groups of the optimisation problem, checked independently."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk import certify, spline
from jaxwalk import problem as P
from jaxwalk.config import CaseConfig
from jaxwalk.dynamics import stance_dynamics


@pytest.fixture(scope="module")
def prob(biped):
    return P.make_problem(biped, CaseConfig(name="t", n_ctrl=8, n_via=12))


def some_ctrl(prob, seed=0):
    rng = np.random.default_rng(seed)
    x = np.zeros((12, prob.n_ctrl - 3))
    x[[3, 9]] = 0.5
    x[[2, 8, 4, 10]] = -0.25
    x += 0.1 * rng.normal(size=x.shape)
    return prob.ctrl(jnp.asarray(x.ravel()))


def test_exact_cost_is_the_positive_work_of_the_dynamics(prob):
    ctrl = some_ctrl(prob)
    t = prob.dense_t
    q, qd, qdd = spline.evaluate_at(ctrl, t, prob.case.step_time)
    out = stance_dynamics(prob.robot, q, qd, qdd, "left")
    power = np.maximum(np.asarray(qd) * np.asarray(out.tau), 0.0).sum(1)
    expected = np.trapezoid(power, t)
    assert float(P.exact_cost(prob, ctrl)) == pytest.approx(expected, rel=1e-12)
    assert len(t) >= 200
    # the smooth surrogate is an upper bound that tends to the exact cost
    ev = P.evaluate(prob, ctrl, prob.dense_basis)
    s1, s2 = (float(P.energy(ev, t, eps)) for eps in (1.0, 0.01))
    assert s1 > s2 > expected and s2 - expected < 0.01 * 12 * prob.case.step_time


def test_virtual_floor_shape(prob):
    c = prob.case
    y = -c.width
    f = lambda x, yy=y: float(P.virtual_floor(prob, jnp.asarray(x), jnp.asarray(yy)))  # noqa: E731
    rear, front, _ = prob.robot.sole_rect
    m, ramp, hc = (
        c.constraints.footprint_margin,
        c.constraints.floor_ramp,
        c.constraints.floor_clearance,
    )
    assert f(-c.stride) == 0 and f(c.stride) == 0  # on the footprints
    assert f(-c.stride + front + m - 1e-4) == 0  # inside the grown footprint
    assert f(0.0) == pytest.approx(hc)  # between them
    assert f(c.stride + front + m + ramp / 2) == pytest.approx(hc / 2, rel=1e-4)  # on the ramp
    assert f(0.0, 0.3) == pytest.approx(hc)
    # continuously differentiable: zero slope where the ramp meets the footprint and the top
    h = 1e-5
    for x0 in (c.stride + front + m, c.stride + front + m + ramp):
        assert abs(f(x0 + h) - f(x0 - h)) / (2 * h) < 1e-3 * hc / ramp
    mid = c.stride + front + m + ramp / 2
    assert (f(mid + h) - f(mid - h)) / (2 * h) == pytest.approx(1.5 * hc / ramp, rel=1e-3)


def test_constraint_groups_have_the_right_sign_and_unit(prob):
    ctrl = some_ctrl(prob)
    ev = P.evaluate(prob, ctrl, prob.via_basis)
    g = P.groups(prob, ev)
    assert set(g) == set(P.GROUPS)
    nv = prob.case.n_via
    # the t = 0 angle rows mirror the t_f rows (symmetric limits) and are left out
    assert g["joint_angle"].shape == ((nv - 1) * 24,) and g["zmp"].shape == (nv * 4,)
    assert g["floor"].shape == ((nv - 2) * len(prob.robot.sole_corners),)
    assert g["swing_position"].shape == (3,)  # at t_f only
    # ZMP group agrees with the ZMP of stance_dynamics
    q, qd, qdd = spline.evaluate(ctrl, prob.via_basis)
    zmp = np.asarray(stance_dynamics(prob.robot, q, qd, qdd, "left").zmp)
    rear, front, hw = prob.robot.sole_rect
    mz = prob.case.constraints.zmp_margin
    zmp_rows = np.asarray(g["zmp"]).reshape(nv, 4)  # rows sample by sample
    np.testing.assert_allclose(zmp_rows[:, 0], zmp[:, 0] - (front - mz), atol=1e-9)
    # moving a joint beyond its limit shows up in joint_angle, by exactly the excess (after
    # t = 0, whose rows are those of t_f for a periodic step)
    bad = ctrl.at[3].add(5.0)
    v = P.violations(prob, bad)
    assert float(v["joint_angle"]) == pytest.approx(
        float(jnp.max(spline.evaluate(bad, prob.via_basis)[0][1:, 3])) - prob.angle_limit[3, 1],
        rel=1e-9,
    )
    # the NLP scales groups and keeps its shapes
    f, ceq, cin = jax.jit(P.nlp(prob))(prob.x_of(ctrl))
    assert ceq.shape == (12,) and cin.ndim == 1 and np.isfinite(float(f))
    rows = P.nlp_rows(prob)
    assert rows["eq"].shape == ceq.shape and rows["in"].shape == cin.shape


def test_knee_range_override(biped):
    case = CaseConfig(name="k", n_ctrl=8, n_via=6)
    case = dataclasses.replace(
        case, constraints=dataclasses.replace(case.constraints, knee_range=(0.2, 1.5))
    )
    prob = P.make_problem(biped, case)
    np.testing.assert_allclose(prob.angle_limit[[3, 9]], [[0.2, 1.5]] * 2)


def _random_points(problem, n, seed=0):
    """n <= 3 random points near the arc guesses: always drawn as 3 guesses, so that a layout's
    guess program compiles once for every test (a batch of 1 is another program)."""
    from jaxwalk.search import initial_guesses  # jitted: traced once, not op by op

    ctrl, _ = initial_guesses(problem, jax.random.PRNGKey(seed), 3, "arc", "float64")
    rng = np.random.default_rng(seed)
    return (problem.x_of(ctrl) + 0.05 * rng.standard_normal((3, problem.n_free)))[:n]


def fixed_case(kind: str) -> CaseConfig:
    """Small fixed-configuration steps (IV-B) that between them take every branch of the
    parameterisation: ``free_ends`` from rest to rest with the angles free at both ends (swing
    pose rows at t = 0 and t_f, no velocity rows); ``given_end`` free angles with given rates at
    t = 0 (pose and velocity rows there) and given angles at t_f (no rows there)."""
    from jaxwalk.config import BoundaryState

    base = CaseConfig(name=kind, periodic=False, n_ctrl=8, n_via=16)
    if kind == "free_ends":
        return dataclasses.replace(
            base, start_state=BoundaryState(swing_x=0.0), end_state=BoundaryState(swing_x=0.3)
        )
    rng = np.random.default_rng(7)
    qd = tuple(0.2 * rng.standard_normal(12))
    q_end = (0.02, 0.05, -0.3, 0.6, -0.3, -0.05, 0.02, 0.05, -0.5, 0.5, 0.0, -0.05)  # inside
    return dataclasses.replace(
        base, start_state=BoundaryState(qd=qd), end_state=BoundaryState(q=q_end, swing_x=0.3)
    )


def op_by_op(fun):
    """fun run without compiling it: for a few points a tenth of the time a program of the
    layout's inverse dynamics takes to compile (about 100 s on 2 cores: unrolled body by body)."""

    def run(*args):
        with jax.disable_jit():
            return fun(*map(jnp.asarray, args))

    return run


def dense_jacobian(problem):
    """x -> (f, c_eq, c_in, grad f, J_eq, J_in). The paper's: the certificate's own program
    (`certify.jacobian`, compiled for `test_certify` too). A fixed step's: `problem.nlp_jacobian`
    op by op."""
    return certify.jacobian(problem) if problem.case.periodic else op_by_op(P.nlp_jacobian(problem))


# (problem fixture or fixed case, the number of equality rows)
NLPS = {"paper": 12, "free_ends": 12, "given_end": 12}


@pytest.fixture(scope="module", params=list(NLPS))
def nlp_problem(request, biped):
    if request.param == "paper":
        return request.getfixturevalue("paper")
    return P.make_problem(biped, fixed_case(request.param))


def test_constraint_jacobian_is_well_posed(nlp_problem):
    """No duplicated or dependent rows: the 12 equalities have full rank at random points (the
    t = 0 swing-pose rows, mirror copies of the t_f rows under the periodic parameterisation,
    are gone; a fixed step has none where its angles are given), and no two rows of the whole
    Jacobian are parallel with the same sign (upper and lower bounds of one quantity are
    antiparallel, which is fine).

    A fixed step has parallel rows that are not a dependence, because they can never be active
    together: next to a boundary at rest (q free, qd = qdd = 0) the first three control points of
    a joint are equal, so in that segment its rate is a fixed multiple of B_3 - q(0) (speed rows
    of one joint at several via points, under one bound), and at rest the stance ankle's torques
    are m g times the ZMP (torque and ZMP rows at the boundary). For every parallel pair the
    test asserts that: their zero sets, parallel planes, lie apart (linearised at the point)."""
    jac = dense_jacobian(nlp_problem)
    names = [g for g in P.EQ_GROUPS + P.IN_GROUPS for _ in P.row_samples(nlp_problem)[g]]
    for x in _random_points(nlp_problem, 3):
        _, c_eq, c_in, _, j_eq, j_in = (np.asarray(a) for a in jac(x))
        assert c_eq.shape == (NLPS[nlp_problem.case.name],)
        s = np.linalg.svd(j_eq, compute_uv=False)
        assert s[-1] > 1e-6 * s[0], s
        j = np.concatenate([j_eq, j_in])
        norm = np.linalg.norm(j, axis=1)
        assert norm.min() > 0  # no constant rows
        u = j / norm[:, None]
        cos = u @ u.T
        np.fill_diagonal(cos, 0.0)
        c = np.concatenate([c_eq, c_in])
        for a, b in zip(*np.nonzero(np.triu(cos) > 1 - 1e-9)):
            assert not nlp_problem.case.periodic, (names[a], names[b])
            assert abs(c[a] / norm[a] - c[b] / norm[b]) > 1e-4, (names[a], names[b])


def test_nlp_jacobian_matches_forward_mode(paper):
    x = _random_points(paper, 1, seed=1)[0]
    fun = P.nlp(paper)
    f, c_eq, c_in, g, j_eq, j_in = certify.jacobian(paper)(x)
    je, ji = jax.jacfwd(lambda x: fun(x)[1:])(x)
    for value, ref in zip((f, c_eq, c_in), fun(x)):  # the primal too
        np.testing.assert_allclose(value, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, jax.grad(lambda x: fun(x)[0])(x), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(j_eq, je, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(j_in, ji, rtol=1e-10, atol=1e-8)


def test_gradient_matches_finite_differences(nlp_problem):
    """The NLP's exact derivatives against central differences in float64 (`problem.nlp` op by
    op: compiled, it would be another program of the layout's inverse dynamics)."""
    x = _random_points(nlp_problem, 1, seed=2)[0]
    _, _, c_in, g, j_eq, j_in = (np.asarray(a) for a in dense_jacobian(nlp_problem)(x))
    fun = op_by_op(P.nlp(nlp_problem))

    rng = np.random.default_rng(0)
    for _ in range(3):
        d = rng.standard_normal(x.shape)
        h = 1e-6
        fp, ep, cp = fun(x + h * d)
        fm, em, cm = fun(x - h * d)
        np.testing.assert_allclose((fp - fm) / (2 * h), g @ d, rtol=1e-5)
        for fd, exact in (((cp - cm) / (2 * h), j_in @ d), ((ep - em) / (2 * h), j_eq @ d)):
            np.testing.assert_allclose(fd, exact, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


@pytest.mark.parametrize("nlp_problem", ["paper", "free_ends"], indirect=True)
def test_structured_model_matches_dense(nlp_problem):
    """nlp_model's products (formed in state space: local B-spline weights, the control points'
    signed selection, per-segment sums) equal the products of the dense Jacobian J (n columns)
    that `certify` uses (`problem.nlp_jacobian`, itself checked against forward mode and finite
    differences above). The Gram matrix skips the rows' known zeros (`problem._gram_structure`:
    box rows, paired torque rows, swing rows at their own via points), so a wrong structure
    shows here; its cost part is checked as G s against the products checked here. The fixed
    step with both ends free has the one non-contiguous row layout, the swing pose at t = 0 and
    t_f; given_end's layout is contiguous, as the paper's."""
    x = _random_points(nlp_problem, 1, seed=3)[0]
    model = P.nlp_model(nlp_problem)
    _, _, _, grad_f, j_eq, j_in = (np.asarray(a) for a in dense_jacobian(nlp_problem)(x))
    rng = np.random.default_rng(1)
    w_eq = rng.standard_normal(len(j_eq))
    w_in = rng.uniform(0, 1, len(j_in)) * (rng.uniform(size=len(j_in)) > 0.8)
    s = rng.standard_normal(x.shape)
    g_eq, g_in = np.full(len(j_eq), 2.0), 3.0 * (w_in > 0)

    def products(x, w_eq, w_in, s, g_eq, g_in):
        lin = model.linearize(x)
        _, d1, d2 = model.phi(lin.power)
        dp, de, di = model.jvp(lin, s)
        zero = jnp.zeros_like(lin.power)
        return {  # grad f = dP^T phi'(P): the cost's part of the products
            "vjp": model.vjp(lin, d1, w_eq, w_in),
            "jvp_eq": de,
            "jvp_in": di,
            "jvp_f": jnp.sum(d1 * dp),
            "gram": model.gram(lin, zero, g_eq, g_in),
            # the cost's part: G s = dP^T diag(phi'') dP s, against the products checked here
            "gram_cost": model.gram(lin, d2, 0.0 * g_eq, 0.0 * g_in) @ s,
            "gram_cost_ref": model.vjp(lin, d2 * dp, 0.0 * w_eq, 0.0 * w_in),
        }

    out = op_by_op(products)(x, w_eq, w_in, s, g_eq, g_in)
    ref = {
        "vjp": grad_f + j_eq.T @ w_eq + j_in.T @ w_in,
        "jvp_eq": j_eq @ s,
        "jvp_in": j_in @ s,
        "jvp_f": grad_f @ s,
        "gram": j_eq.T @ (g_eq[:, None] * j_eq) + j_in.T @ (g_in[:, None] * j_in),
    }
    a_eq, a_in, a_f = np.abs(j_eq), np.abs(j_in), np.abs(grad_f)
    size = {  # the same sums of absolute values: what the rounding scales with
        "vjp": a_f + a_eq.T @ np.abs(w_eq) + a_in.T @ w_in,
        "jvp_eq": a_eq @ np.abs(s),
        "jvp_in": a_in @ np.abs(s),
        "jvp_f": a_f @ np.abs(s),
        "gram": a_eq.T @ (g_eq[:, None] * a_eq) + a_in.T @ (g_in[:, None] * a_in),
    }
    cost, cost_ref = (np.asarray(out.pop(k)) for k in ("gram_cost", "gram_cost_ref"))
    np.testing.assert_allclose(cost, cost_ref, rtol=0, atol=1e-12 * np.abs(cost_ref).max())
    for k, mine in out.items():
        np.testing.assert_array_less(np.abs(np.asarray(mine) - ref[k]), 1e-12 * size[k] + 1e-300)
