import numpy as np
import pytest

from jaxwalk import spline


def test_basis_reproduces_polynomials_of_degree_up_to_3():
    # Control points sampled from a cubic reproduce it exactly under the cubic B-spline only in
    # the interior sense; instead check against the closed form of each segment.
    n, tf = 9, 0.8
    rng = np.random.default_rng(0)
    ctrl = rng.normal(size=(2, n))
    t = np.linspace(0, tf, 101)
    b = spline.basis(n, t, tf)
    q = ctrl @ b[0]
    h = (n - 3) / tf
    for k, tk in enumerate(t):
        s = tk * h
        j = min(int(np.floor(s)), n - 4)
        u = s - j
        m = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]) / 6
        ref = np.array([1, u, u * u, u**3]) @ m @ ctrl[:, j : j + 4].T
        np.testing.assert_allclose(q[:, k], ref, atol=1e-12)


def test_constant_and_linear_control_points_give_constant_and_linear_motion():
    n, tf = 12, 0.8
    t = np.linspace(0, tf, 50)
    b = spline.basis(n, t, tf)
    np.testing.assert_allclose(np.ones(n) @ b[0], 1.0, atol=1e-12)
    np.testing.assert_allclose(np.ones(n) @ b[1], 0.0, atol=1e-9)
    lin = np.arange(n, dtype=float)  # control points on a line -> q = 1 + t h
    h = (n - 3) / tf
    np.testing.assert_allclose(lin @ b[0], 1 + t * h, atol=1e-12)
    np.testing.assert_allclose(lin @ b[1], h, atol=1e-9)
    np.testing.assert_allclose(lin @ b[2], 0.0, atol=1e-7)


def test_derivatives_match_finite_differences():
    n, tf = 10, 1.3
    ctrl = np.random.default_rng(1).normal(size=(n,))
    t = np.linspace(0.01, tf - 0.01, 37)
    eps = 1e-6
    q, qd, qdd = (ctrl @ b for b in spline.basis(n, t, tf))
    qp, qdp, _ = (ctrl @ b for b in spline.basis(n, t + eps, tf))
    qm, qdm, _ = (ctrl @ b for b in spline.basis(n, t - eps, tf))
    np.testing.assert_allclose((qp - qm) / (2 * eps), qd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose((qdp - qdm) / (2 * eps), qdd, rtol=1e-5, atol=1e-5)


def test_last_sample_belongs_to_last_segment_and_is_continuous():
    n, tf = 8, 0.8
    ctrl = np.random.default_rng(2).normal(size=(n,))
    b_end = spline.basis(n, [tf], tf)[:, :, 0]
    b_near = spline.basis(n, [tf * (1 - 1e-9)], tf)[:, :, 0]
    np.testing.assert_allclose(ctrl @ b_end.T, ctrl @ b_near.T, atol=1e-6)
    # the end state depends on the last three control points only
    assert np.all(b_end[:, : n - 3] == 0)


def test_boundary_maps_round_trip():
    n, tf = 12, 0.8
    rng = np.random.default_rng(3)
    q, qd, qdd = rng.normal(size=(3, 5))
    c3 = spline.boundary_ctrl(q, qd, qdd, n, tf)
    back = spline.boundary_state(c3, n, tf)
    for a, b in zip(back, (q, qd, qdd)):
        np.testing.assert_allclose(np.asarray(a), b, atol=1e-10)
    # and the spline really starts there
    free = rng.normal(size=(5, n - 6))
    ctrl = np.asarray(spline.fixed_ctrl(free, (q, qd, qdd), (qdd, q, qd), n, tf))
    s0 = [ctrl @ b for b in spline.basis(n, [0.0], tf)]
    s1 = [ctrl @ b for b in spline.basis(n, [tf], tf)]
    for got, want in zip(s0, (q, qd, qdd)):
        np.testing.assert_allclose(got[:, 0], want, atol=1e-9)
    for got, want in zip(s1, (qdd, q, qd)):
        np.testing.assert_allclose(got[:, 0], want, atol=1e-9)


def test_evaluate_batches_and_layout():
    n, tf = 12, 0.8
    ctrl = np.random.default_rng(4).normal(size=(3, 12, n))
    t = np.linspace(0, tf, 7)
    q, qd, qdd = spline.evaluate_at(ctrl, t, tf)
    assert q.shape == (3, 7, 12)
    np.testing.assert_allclose(np.asarray(q)[1, 4, 5], ctrl[1, 5] @ spline.basis(n, t, tf)[0][:, 4])


@pytest.mark.parametrize("n", [6, 12, 20])
def test_periodic_parameterisation_mirrors_the_state(n):
    tf = 0.8
    rng = np.random.default_rng(n)
    mirror_index = np.r_[np.arange(6, 12), np.arange(6)]
    mirror_sign = np.tile([-1, -1, 1, 1, 1, -1], 2).astype(float)
    free = rng.normal(size=(4, 12, spline.n_free(n)))
    ctrl = np.asarray(spline.periodic_ctrl(free, mirror_index, mirror_sign))
    assert ctrl.shape == (4, 12, n)
    b = spline.basis(n, [0.0, tf], tf)
    for d in range(3):
        s = ctrl @ b[d]  # (4, 12, 2)
        np.testing.assert_allclose(s[:, :, 0], s[:, mirror_index, 1] * mirror_sign, atol=1e-9)
    np.testing.assert_allclose(np.asarray(spline.periodic_free(ctrl)), free)


def test_too_few_control_points_rejected():
    with pytest.raises(ValueError, match="n_ctrl"):
        spline.n_free(5)


@pytest.mark.parametrize("n", [6, 12, 17])
def test_basis_matches_scipy_bspline(n):
    """The uniform cubic B-spline against an independent implementation (scipy's de Boor): knots
    spaced tf / (n - 3), three of them before t = 0 and after t_f, so [0, t_f] is the base
    interval; positions and both derivatives."""
    from scipy.interpolate import BSpline

    tf = 0.8
    knots = (np.arange(n + 4) - 3) * tf / (n - 3)
    ctrl = np.random.default_rng(n).normal(size=n)
    t = np.linspace(0.0, tf, 257)
    b = spline.basis(n, t, tf)
    ref = BSpline(knots, ctrl, 3)
    for d in range(3):
        want = ref.derivative(d)(t) if d else ref(t)
        np.testing.assert_allclose(ctrl @ b[d], want, rtol=1e-10, atol=1e-10 * (n / tf) ** d)
