"""The certificate of a local minimum: first-order KKT conditions of the scaled NLP, in float64.

One rule judges every solver (the batched search, IPOPT, SLSQP) on the same NLP (`problem.nlp`):

    minimise f(x)  subject to  c_eq(x) = 0,  c_in(x) <= 0,

with the Lagrangian L = f + lam_eq . c_eq + lam_in . c_in and lam_in >= 0 (IPOPT's and casadi's
sign convention for upper bounds). A point x with multipliers (lam_eq, lam_in) is **certified**
when, in float64,

- it is feasible: every constraint group holds to `tol` (1e-3) in its own unit (m, rad, rad/s,
  N m, N) at the via points (the project's rule, `problem.violations`);
- it is stationary: ||grad f + J_eq^T lam_eq + J_in^T lam_in||_inf / s_d <= stat_tol;
- it is complementary: max_i lam_in_i |c_in_i| / s_c <= comp_tol,

where, as in IPOPT (Waechter and Biegler 2006, eq. 5), s_d = max(s_max, mean |lam|) / s_max and
s_c = max(s_max, mean lam_in) / s_max with s_max = 100. The scaling only grows with the *mean*
multiplier over all 4170 rows, so a handful of huge multipliers cancelling each other cannot make
a non-stationary point pass (the old test divided by the largest term of the balance). Negative
inequality multipliers are clipped to zero before the test, so a wrong sign shows up as a
stationarity residual.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import problem as P
from jaxwalk import programs

S_MAX = 100.0
TOL = 1e-3  # feasibility, each group in its own unit
STAT_TOL = 1e-4  # scaled NLP units (f is J / 10, rows are scaled by GROUPS)
COMP_TOL = 1e-4


class Certificate(NamedTuple):
    """The KKT measures of one point (leading batch axes where vmapped).

    certified: bool, all three tests pass. feasible: bool, every group <= tol in its unit.
    max_violation: largest group violation in its own unit. stationarity, complementarity: the
    scaled measures above. s_d, s_c: the scalings used.
    """

    certified: jax.Array
    feasible: jax.Array
    max_violation: jax.Array
    stationarity: jax.Array
    complementarity: jax.Array
    s_d: jax.Array
    s_c: jax.Array


def kkt(problem: P.Problem, x, lam_eq, lam_in, tol=TOL, stat_tol=STAT_TOL, comp_tol=COMP_TOL):
    """The certificate of one start (traceable: jit or vmap it; `certify` jits it)."""
    return _kkt(problem, x, lam_eq, lam_in, tol, stat_tol, comp_tol)[0]


def _kkt(problem, x, lam_eq, lam_in, tol, stat_tol, comp_tol):
    """(Certificate, the exact derivatives (f, c_eq, c_in, grad f, J_eq, J_in)) of one start.

    The gradient of the Lagrangian is formed from the dense forward-mode Jacobian, the one the
    least-squares multipliers need too, so that a layout compiles one program for both (a
    reverse-mode gradient through the inverse dynamics compiled as long again)."""
    parts = P.nlp_jacobian(problem)(x)
    _, _, c_in, g, j_eq, j_in = parts
    lam_in = jnp.maximum(lam_in, 0.0)
    grad = g + j_eq.T @ lam_eq + j_in.T @ lam_in
    n_mult = lam_eq.shape[-1] + lam_in.shape[-1]
    mean = (jnp.sum(jnp.abs(lam_eq)) + jnp.sum(lam_in)) / n_mult
    s_d = jnp.maximum(S_MAX, mean) / S_MAX
    s_c = jnp.maximum(S_MAX, jnp.mean(lam_in)) / S_MAX
    stat = jnp.max(jnp.abs(grad)) / s_d
    comp = jnp.max(lam_in * jnp.abs(c_in)) / s_c
    viol = P.violations(problem, problem.ctrl(x))
    max_v = jnp.max(jnp.stack(list(viol.values())))
    feasible = max_v <= tol
    ok = feasible & (stat <= stat_tol) & (comp <= comp_tol)
    return Certificate(ok, feasible, max_v, stat, comp, s_d, s_c), parts


@jax.jit
def _point_program(problem, x, lam_eq, lam_in, tols):
    return _kkt(problem.astype(x.dtype), x, lam_eq, lam_in, *tols)


def _point(problem, x, lam_eq, lam_in, tols):
    """One program per robot and layout, whatever the number of points: a batch is certified
    point by point, so a point's certificate is the same bits in any batch. A stored program
    (`programs`): a later process neither traces it (10 s on the paper layout) nor compiles it."""
    return programs.call("certificate", _point_program, (problem, x, lam_eq, lam_in, tols))


def certify(
    problem: P.Problem,
    x,
    lam_eq,
    lam_in,
    *,
    tol: float = TOL,
    stat_tol: float = STAT_TOL,
    comp_tol: float = COMP_TOL,
) -> Certificate:
    """The certificate of one point (n,) or of a batch (S, n), in float64 (numpy results).

    Args:
      x: decision vector(s) of `problem.nlp`.
      lam_eq: (m_eq,) or (S, m_eq) equality multipliers.
      lam_in: (m_in,) or (S, m_in) inequality multipliers, >= 0 (convention above).
      tol, stat_tol, comp_tol: feasibility (own units), stationarity and complementarity
        tolerances (the case's `solver.tol`, `solver.stat_tol`, `solver.comp_tol`).
    """
    x = np.asarray(x, np.float64)
    one = x.ndim == 1
    x, lam_eq, lam_in = (np.atleast_2d(np.asarray(a, np.float64)) for a in (x, lam_eq, lam_in))
    tols = np.asarray([tol, stat_tol, comp_tol], np.float64)
    each = [jax.tree.map(np.asarray, _point(problem, *a, tols)[0]) for a in zip(x, lam_eq, lam_in)]
    out = Certificate(*(np.array([getattr(c, f) for c in each]) for f in Certificate._fields))
    return jax.tree.map(lambda a: a[0], out) if one else out


def least_squares_multipliers(problem: P.Problem, x, active=1e-3):
    """The multipliers that make x as stationary as any can: min ||grad f + J^T lam|| over lam_eq
    free and lam_in >= 0 on the rows within `active` (scaled) of their bound, 0 elsewhere.

    For a solver that returns no multipliers, and to show that a point is not a KKT point
    whatever multipliers one picks. Returns (lam_eq (m_eq,), lam_in (m_in,)), numpy.
    """
    parts = (np.asarray(a) for a in jacobian(problem)(jnp.asarray(x, jnp.float64)))
    return _least_squares(*parts, active)


def _least_squares(f, ce, ci, g, je, ji, active):
    from scipy.optimize import lsq_linear

    act = np.flatnonzero(ci >= -active)
    a = np.concatenate([je, ji[act]], 0).T  # (n, m_eq + |A|)
    lo = np.r_[np.full(len(ce), -np.inf), np.zeros(len(act))]
    sol = lsq_linear(a, -g, bounds=(lo, np.full(len(lo), np.inf)), lsmr_tol="auto")
    lam_in = np.zeros(len(ci))
    lam_in[act] = sol.x[len(ce) :]
    return sol.x[: len(ce)], lam_in


ACTIVE_SETS = (1e-6, 1e-5, 1e-4, 1e-3)  # scaled distances to the bound tried as the active set


def certify_kkt_point(
    problem: P.Problem,
    x,
    lam_eq,
    lam_in,
    *,
    tol: float = TOL,
    stat_tol: float = STAT_TOL,
    comp_tol: float = COMP_TOL,
):
    """`certify` a batch (S, n) with the solver's own multipliers and, for each feasible point
    they do not certify, again with `least_squares_multipliers` on each active set of
    ACTIVE_SETS (the KKT conditions ask whether *some* multipliers exist; a solver's running
    estimates lag its iterate). Every solver's points are judged this way.

    Returns:
      (Certificate (S,) fields, lam_eq (S, m_eq), lam_in (S, m_in)): the multipliers that
      certified each point; for a feasible point that none certify, those that came closest
      (the smallest max(stationarity / stat_tol, complementarity / comp_tol) of the solver's
      own and the least-squares ones), so that the stationarity and complementarity reported
      for it are the best any of these multipliers give, not those of the solver's own
      (for SLSQP, which returns none, that would be the bare cost gradient); else the
      solver's own. `certify(problem, x, lam_eq, lam_in)` re-checks every point directly.
    """
    x = np.atleast_2d(np.asarray(x, np.float64))
    lam_eq = np.array(np.atleast_2d(lam_eq), np.float64)
    lam_in = np.array(np.atleast_2d(lam_in), np.float64)
    kw = dict(tol=tol, stat_tol=stat_tol, comp_tol=comp_tol)
    cert = certify(problem, x, lam_eq, lam_in, **kw)
    fields = {k: np.array(v) for k, v in cert._asdict().items()}

    def gap(stat, comp):  # how far a feasible point's multipliers are from certifying it
        return max(float(stat) / stat_tol, float(comp) / comp_tol)

    for i in np.flatnonzero(fields["feasible"] & ~fields["certified"]):
        parts = [np.asarray(a) for a in jacobian(problem)(jnp.asarray(x[i]))]
        closest = gap(fields["stationarity"][i], fields["complementarity"][i])
        for active in ACTIVE_SETS:
            le, li = _least_squares(*parts, active)
            c = certify(problem, x[i], le, li, **kw)
            g = gap(c.stationarity, c.complementarity)  # <= 1 where certified, > 1 where not
            if g < closest:
                closest = g
                for k, v in c._asdict().items():
                    fields[k][i] = v
                lam_eq[i], lam_in[i] = le, li
            if bool(c.certified):
                break
    return Certificate(**fields), lam_eq, lam_in


def jacobian(problem: P.Problem):
    """`problem.nlp_jacobian` at one point: x -> (f, c_eq, c_in, grad f, J_eq, J_in), by the
    certificate's own program (compiled once per robot and layout)."""

    rows = P.nlp_rows(problem)
    sizes = len(rows["eq"]), len(rows["in"])

    def jac(x):
        # host arrays, as `certify` passes them: a device array (the result of a jitted
        # function) is committed to its device, and a committed argument is another program
        x = np.asarray(x)
        zeros = [np.zeros(n, x.dtype) for n in sizes]
        return _point(problem, x, *zeros, np.asarray([TOL, STAT_TOL, COMP_TOL], x.dtype))[1]

    return jac
