"""Cost and constraint groups of the optimisation problem, checked independently."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk import problem as P
from jaxwalk import spline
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


def test_constraint_groups_have_the_right_sign_and_unit(prob):
    ctrl = some_ctrl(prob)
    ev = P.evaluate(prob, ctrl, prob.via_basis)
    g = P.groups(prob, ev)
    assert set(g) == set(P.GROUPS)
    nv = prob.case.n_via
    assert g["joint_angle"].shape == (nv * 24,) and g["zmp"].shape == (nv * 4,)
    # ZMP group agrees with the ZMP of stance_dynamics
    q, qd, qdd = spline.evaluate(ctrl, prob.via_basis)
    zmp = np.asarray(stance_dynamics(prob.robot, q, qd, qdd, "left").zmp)
    rear, front, hw = prob.robot.sole_rect
    mz = prob.case.constraints.zmp_margin
    np.testing.assert_allclose(np.asarray(g["zmp"][:nv]), zmp[:, 0] - (front - mz), atol=1e-9)
    # moving a joint beyond its limit shows up in joint_angle, by exactly the excess
    bad = ctrl.at[3].add(5.0)
    v = P.violations(prob, bad)
    assert float(v["joint_angle"]) == pytest.approx(
        float(jnp.max(spline.evaluate(bad, prob.via_basis)[0][:, 3])) - prob.angle_limit[3, 1],
        rel=1e-9,
    )
    # the NLP scales groups and keeps its shapes
    f, ceq, cin = jax.jit(P.nlp(prob))(prob.x_of(ctrl))
    assert ceq.shape == (24,) and cin.ndim == 1 and np.isfinite(float(f))


def test_knee_range_override(biped):
    case = CaseConfig(name="k", n_ctrl=8, n_via=6)
    case = dataclasses.replace(
        case, constraints=dataclasses.replace(case.constraints, knee_range=(0.2, 1.5))
    )
    prob = P.make_problem(biped, case)
    np.testing.assert_allclose(prob.angle_limit[[3, 9]], [[0.2, 1.5]] * 2)
