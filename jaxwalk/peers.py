"""Established solvers on jaxwalk's own NLP, for `jaxwalk bench peers`.

The same scaled NLP as the batched solver (`problem.nlp`: the same surrogate cost, equalities and
inequalities), the same starts, and the same certificate (`certify.certify`) judge every solver.

- **IPOPT** (Waechter and Biegler 2006) through casadi (`pip install -e '.[peers]'`): exact
  first derivatives from JAX (`problem.nlp_jacobian`, float64), the Lagrangian Hessian by
  IPOPT's limited-memory quasi-Newton approximation.
- **SLSQP** (Kraft 1988) through scipy, with finite-difference derivatives: the paper's method
  (SQP with numerical derivatives, section IV).

Both run one start at a time on one core (the JAX functions are jitted once per problem).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxwalk import problem as P


class PeerResult(NamedTuple):
    """One start solved by a peer: x (n,), multipliers in jaxwalk's sign convention
    (L = f + lam_eq.c_eq + lam_in.c_in, lam_in >= 0; None where the solver gives none)."""

    x: np.ndarray
    lam_eq: np.ndarray | None
    lam_in: np.ndarray | None
    iterations: int
    time_s: float
    status: str


@functools.cache
def _jitted(problem: P.Problem):
    fun = jax.jit(P.nlp(problem))
    jac = jax.jit(P.nlp_jacobian(problem))
    return fun, jac


def compile_functions(problem: P.Problem, x0) -> float:
    """Compile the float64 functions a peer calls (so that its timing is solving only); s."""
    fun, jac = _jitted(problem)
    t = time.perf_counter()
    x = jnp.asarray(x0, jnp.float64)
    jax.block_until_ready(fun(x))
    jax.block_until_ready(jac(x))
    return time.perf_counter() - t


class _Cache:
    """Last point's values and Jacobian: the solvers ask for f, c, grad and Jacobian separately."""

    def __init__(self, problem: P.Problem):
        self.fun, self.jac = _jitted(problem)
        self.xv = self.xj = None
        self.n_fun = self.n_jac = 0

    def values(self, x):
        x = np.asarray(x, np.float64).ravel()
        if self.xv is None or not np.array_equal(x, self.xv):
            f, ce, ci = self.fun(jnp.asarray(x))
            self.v = (float(f), np.asarray(ce), np.asarray(ci))
            self.xv = x.copy()
            self.n_fun += 1
        return self.v

    def derivatives(self, x):
        x = np.asarray(x, np.float64).ravel()
        if self.xj is None or not np.array_equal(x, self.xj):
            f, ce, ci, g, je, ji = self.jac(jnp.asarray(x))
            self.d = (np.asarray(g), np.asarray(je), np.asarray(ji))
            self.xj = x.copy()
            self.n_jac += 1
        return self.d


def ipopt(
    problem: P.Problem,
    x0,
    *,
    max_time: float = 1800.0,
    tol: float = 1e-8,
    max_iter: int = 20000,
    print_level: int = 0,
) -> PeerResult:
    """IPOPT from x0 with exact Jacobians and a limited-memory Hessian, to its own convergence
    (tol, IPOPT's default 1e-8) or until max_time s of CPU time."""
    try:
        import casadi as ca
    except ImportError as e:  # pragma: no cover - depends on the optional extra
        raise RuntimeError("IPOPT needs casadi: pip install -e '.[peers]'") from e
    cache = _Cache(problem)
    x0 = np.asarray(x0, np.float64)
    f0, ce0, ci0 = cache.values(x0)
    n, m_eq, m_in = len(x0), len(ce0), len(ci0)
    m = m_eq + m_in
    dense = ca.Sparsity.dense

    class Jac(ca.Callback):
        def __init__(self, name, opts):
            ca.Callback.__init__(self)
            self.construct(name, opts)

        def get_n_in(self):
            return 3  # x, nominal f, nominal g

        def get_n_out(self):
            return 2

        def get_sparsity_in(self, i):
            return [dense(n, 1), dense(1, 1), dense(m, 1)][i]

        def get_sparsity_out(self, i):
            return [dense(1, n), dense(m, n)][i]

        def eval(self, arg):
            g, je, ji = cache.derivatives(np.asarray(arg[0]))
            return [g.reshape(1, n), np.concatenate([je, ji], 0)]

    class FG(ca.Callback):
        def __init__(self, name, opts):
            ca.Callback.__init__(self)
            self.construct(name, opts)

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 2

        def get_sparsity_in(self, i):
            return dense(n, 1)

        def get_sparsity_out(self, i):
            return [dense(1, 1), dense(m, 1)][i]

        def eval(self, arg):
            f, ce, ci = cache.values(np.asarray(arg[0]))
            return [f, np.concatenate([ce, ci])]

        def has_jacobian(self):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            self.jac_cb = Jac(name, opts)
            return self.jac_cb

    fg = FG("jaxwalk_nlp", {})
    xs = ca.MX.sym("x", n)
    out = fg(xs)
    opts = {
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.max_cpu_time": max_time,
        "ipopt.print_level": print_level,
        "print_time": False,
        "ipopt.sb": "yes",
    }
    solver = ca.nlpsol("ipopt", "ipopt", {"x": xs, "f": out[0], "g": out[1]}, opts)
    lbg = np.r_[np.zeros(m_eq), np.full(m_in, -np.inf)]
    ubg = np.zeros(m)
    t = time.process_time()
    sol = solver(x0=x0, lbg=lbg, ubg=ubg)
    dt = time.process_time() - t
    st = solver.stats()
    lam = np.asarray(sol["lam_g"]).ravel()
    return PeerResult(
        x=np.asarray(sol["x"]).ravel(),
        lam_eq=lam[:m_eq],
        lam_in=lam[m_eq:],
        iterations=int(st.get("iter_count", -1)),
        time_s=dt,
        status=str(st.get("return_status", "")),
    )


def slsqp(
    problem: P.Problem, x0, *, max_time: float = 1800.0, max_iter: int = 1000, ftol: float = 1e-10
) -> PeerResult:
    """scipy's SLSQP from x0 with finite-difference gradients and Jacobians (the paper's SQP
    with numerical derivatives); stopped after max_time s of CPU time."""
    from scipy.optimize import minimize

    cache = _Cache(problem)
    x0 = np.asarray(x0, np.float64)
    t0 = time.process_time()

    class _Timeout(Exception):
        pass

    def f(x):
        if time.process_time() - t0 > max_time:
            raise _Timeout
        return cache.values(x)[0]

    cons = [
        {"type": "eq", "fun": lambda x: cache.values(x)[1]},
        {"type": "ineq", "fun": lambda x: -cache.values(x)[2]},  # scipy: fun(x) >= 0
    ]
    best = {"x": x0, "nit": 0}

    def cb(xk):
        best["x"], best["nit"] = np.array(xk), best["nit"] + 1

    try:
        res = minimize(
            f, x0, method="SLSQP", constraints=cons, callback=cb,
            options={"maxiter": max_iter, "ftol": ftol},
        )  # fmt: skip
        x, nit, status = res.x, int(res.nit), f"{res.status}: {res.message}"
        mult = getattr(res, "multipliers", None)
    except _Timeout:
        x, nit, status, mult = best["x"], best["nit"], f"stopped at {max_time:.0f} s", None
    lam_eq = lam_in = None
    if isinstance(mult, dict):  # scipy >= 1.16: multipliers of fun(x) >= 0 rows, >= 0
        lam_eq = -np.asarray(mult.get("eq", []), float)
        lam_in = np.asarray(mult.get("ineq", []), float)
    return PeerResult(
        x=np.asarray(x, float),
        lam_eq=lam_eq,
        lam_in=lam_in,
        iterations=nit,
        time_s=time.process_time() - t0,
        status=status,
    )
