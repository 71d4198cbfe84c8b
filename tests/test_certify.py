"""The certificate of a local minimum: it rejects what the old convergence test accepted."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk import certify as C

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def old_points(paper):
    """Two starts of the previous solver's 500-start paper search that it marked converged (its
    scaled stationarity 5.5e-3 and 9.8e-3 passed its 1e-2 test): feasible, not stationary."""
    d = np.load(DATA / "old_solver_points.npz")
    return paper.x_of(jnp.asarray(d["ctrl"])), d


def test_rejects_the_points_the_old_test_accepted(paper, old_points):
    x, d = old_points
    assert np.all(d["old_stationarity"] <= 1e-2)  # what the old test accepted
    for xi in x:
        # the most favourable multipliers there are (least squares on the near-active rows)
        lam_eq, lam_in = C.least_squares_multipliers(paper, xi)
        cert = C.certify(paper, xi, lam_eq, lam_in)
        assert bool(cert.feasible)  # feasible to 1e-3 in every unit ...
        assert not bool(cert.certified)  # ... but no multipliers make it a KKT point
        assert float(cert.stationarity) > 1e3 * C.STAT_TOL


def test_large_multipliers_cannot_make_a_point_pass(paper, old_points):
    """The scaling grows with the mean multiplier only: cancelling huge multipliers on a few rows
    (what let the old test pass) leave the residual and the scale where they were."""
    x = old_points[0][0]
    lam_eq, lam_in = C.least_squares_multipliers(paper, x)
    base = C.certify(paper, x, lam_eq, lam_in)
    huge = lam_in.copy()
    k = np.flatnonzero(huge > 0)[:2]
    huge[k] += 5e4  # 2 of 4158 rows: the mean grows by ~25, below s_max = 100
    cert = C.certify(paper, x, lam_eq, huge)
    assert float(cert.s_d) == pytest.approx(float(base.s_d))
    assert not bool(cert.certified) and float(cert.stationarity) > float(base.stationarity)


def test_negative_multipliers_are_clipped(paper, old_points):
    x = old_points[0][0]
    lam_eq, lam_in = C.least_squares_multipliers(paper, x)
    some = np.zeros_like(lam_in)
    some[::50] = 10.0
    a = C.certify(paper, x, lam_eq, some)
    b = C.certify(paper, x, lam_eq, -some)  # a wrong sign counts as zero
    c = C.certify(paper, x, lam_eq, np.zeros_like(lam_in))
    assert float(b.stationarity) == pytest.approx(float(c.stationarity), rel=1e-12)
    assert float(a.stationarity) != pytest.approx(float(c.stationarity))


def test_batch_equals_one_by_one(paper, old_points):
    x = old_points[0]
    lam_eq = np.zeros((2, 12))
    lam_in = np.zeros((2, len(C.least_squares_multipliers(paper, x[0])[1])))
    batch = C.certify(paper, x, lam_eq, lam_in)
    for i in range(2):
        one = C.certify(paper, x[i], lam_eq[i], lam_in[i])
        assert float(one.stationarity) == pytest.approx(float(batch.stationarity[i]), rel=1e-12)


def test_an_uncertified_point_is_reported_with_its_closest_multipliers(paper, old_points):
    """A feasible point that no multipliers certify is reported with the multipliers that came
    closest, not the solver's own: for a solver that gives none (SLSQP), zeros would report the
    bare cost gradient as its stationarity. The returned multipliers re-check to the numbers."""
    x = old_points[0]
    m_in = len(C.least_squares_multipliers(paper, x[0])[1])
    none_eq, none_in = np.zeros((2, 12)), np.zeros((2, m_in))
    cert, lam_eq, lam_in = C.certify_kkt_point(paper, x, none_eq, none_in)
    bare = C.certify(paper, x, none_eq, none_in)
    for i in range(2):
        assert bool(cert.feasible[i]) and not bool(cert.certified[i])
        tried = [C.certify(paper, x[i], *C.least_squares_multipliers(paper, x[i], a))
                 for a in C.ACTIVE_SETS]  # fmt: skip
        gaps = [max(float(c.stationarity) / C.STAT_TOL, float(c.complementarity) / C.COMP_TOL)
                for c in [_entry(bare, i)] + tried]  # fmt: skip
        reported = max(float(cert.stationarity[i]) / C.STAT_TOL,
                       float(cert.complementarity[i]) / C.COMP_TOL)  # fmt: skip
        assert reported == pytest.approx(min(gaps), rel=1e-9)
        again = C.certify(paper, x[i], lam_eq[i], lam_in[i])
        assert float(again.stationarity) == pytest.approx(float(cert.stationarity[i]), rel=1e-9)
    assert np.any(np.asarray(cert.stationarity) < np.asarray(bare.stationarity))


def _entry(cert, i):
    """Entry i of a batched Certificate."""
    return type(cert)(*(np.asarray(v)[i] for v in cert))
