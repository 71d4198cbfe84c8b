"""Established solvers on jaxwalk's own NLP, for `jaxwalk bench peers`.

The same scaled NLP as the batched solver (`problem.nlp`: the same surrogate cost, equalities and
inequalities), the same starts, and the same certificate (`certify.certify`) judge every solver.

- **IPOPT** (Waechter and Biegler 2006) through casadi (`pip install -e '.[peers]'`): exact
  first derivatives from JAX (`problem.nlp_jacobian`, float64) with their sparsity declared,
  and the Lagrangian Hessian by IPOPT's limited-memory quasi-Newton approximation, or exact
  (`problem.nlp_hessian`, `hessian="exact"`).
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


class _Jitted(NamedTuple):
    fun: object  # x -> (f, c_eq, c_in)
    jac: object  # x -> (f, c_eq, c_in, grad f, J_eq, J_in)
    hess: object  # (x, sigma, lam_eq, lam_in) -> Lagrangian Hessian
    state_derivatives: object  # x -> {group: (36, K_g, rows) d row / d via-point state}


@functools.cache
def _jitted(problem: P.Problem) -> _Jitted:
    """The float64 functions every peer calls, jitted once per problem (compiled on first use)."""
    return _Jitted(
        fun=jax.jit(P.nlp(problem)),
        jac=jax.jit(P.nlp_jacobian(problem)),
        hess=jax.jit(P.nlp_hessian(problem)),
        state_derivatives=jax.jit(lambda x: P.state_jacobian(problem, x)[1][1]),
    )


def compile_functions(problem: P.Problem, x0, hessian: bool = False) -> float:
    """Compile the float64 functions a peer calls (so that its timing is solving only); s.

    The exact Hessian (`hessian`) is a forward-over-reverse program through the dynamics: on
    the paper's case it compiles for about 6 minutes and 20 GB once (then from the persistent
    cache), so it is compiled only where IPOPT's exact-Hessian mode asks for it."""
    fun, jac, hess, _ = _jitted(problem)
    t = time.perf_counter()
    x = jnp.asarray(x0, jnp.float64)
    _, ce, ci = jax.block_until_ready(fun(x))
    jax.block_until_ready(jac(x))
    if hessian:
        jax.block_until_ready(hess(x, 1.0, jnp.zeros_like(ce), jnp.zeros_like(ci)))
    return time.perf_counter() - t


def structure(problem: P.Problem, x0, points: int = 3):
    """The sparsity of the constraint Jacobian (m, n) and of the Lagrangian Hessian (n, n), bool.

    Every row depends on its own via point's state only, and that state on the few x that the
    B-spline's local support ties to it (`S`, exact zeros of the linear map x -> state). Which of
    the 36 state components a row depends on is read per group and per row slot from the state
    derivatives at `points` random points near x0, united over all of the group's via points,
    so that a branch taken at one via point (a kink of the virtual floor, say) counts at all of
    them. x_n and x_m meet in the Hessian only through a via point whose state both move.
    Declared to IPOPT, the patterns keep MUMPS from factorising a dense 4000 x 100 block.
    """
    rng = np.random.default_rng(0)
    x0 = np.asarray(x0, np.float64)
    s_of_x = jax.jacfwd(lambda x: jnp.concatenate(P.via_states(problem, x), -1))(jnp.asarray(x0))
    s_nz = np.abs(np.asarray(s_of_x)) > 0  # (K, 36, n)
    sj = _jitted(problem).state_derivatives
    dep = {}
    for _ in range(points):
        d_blocks = sj(jnp.asarray(x0 + 0.05 * rng.standard_normal(x0.shape)))
        for g, d in d_blocks.items():  # d: (36, K_g, r)
            nz = (np.abs(np.asarray(d)) > 0).any(1)  # (36, r)
            dep[g] = dep.get(g, False) | nz
    smp = P.group_samples(problem, len(problem.via_t))
    rows = []
    for kind in ("eq", "in"):
        for g in P.EQ_GROUPS if kind == "eq" else P.IN_GROUPS:
            # row (k, slot): the x that move any state component the slot depends on, at k
            rows.append(np.einsum("kdn,dr->krn", s_nz, dep[g])[smp[g]].reshape(-1, s_nz.shape[-1]))
    j_nz = np.concatenate(rows) > 0
    moves = s_nz.any(1)  # (K, n): x_n moves via point k's state
    h_nz = (moves[:, :, None] & moves[:, None, :]).any(0)
    return j_nz, h_nz


def _sparsity(nz: np.ndarray, upper: bool = False):
    """casadi Sparsity of a boolean pattern (its upper triangle where `upper`)."""
    import casadi as ca

    if upper:
        nz = np.triu(nz)
    r, c = np.nonzero(nz)
    return ca.Sparsity.triplet(nz.shape[0], nz.shape[1], r.tolist(), c.tolist())


def _nonzeros(sparsity, a: np.ndarray):
    """casadi DM with the given sparsity holding a's entries there (column-major order)."""
    import casadi as ca

    r, c = sparsity.get_triplet()
    return ca.DM(sparsity, a[np.asarray(r), np.asarray(c)])


@functools.cache
def _callback_base():
    """A casadi Callback given by its input and output sparsities and an eval function
    (casadi is an optional extra, so the class is made on first use)."""
    import casadi as ca

    class Callback(ca.Callback):
        def __init__(self, name, sparsity_in, sparsity_out, fn, opts=None):
            ca.Callback.__init__(self)
            self._in, self._out, self._fn = sparsity_in, sparsity_out, fn
            self.construct(name, opts or {})

        def get_n_in(self):
            return len(self._in)

        def get_n_out(self):
            return len(self._out)

        def get_sparsity_in(self, i):
            return self._in[i]

        def get_sparsity_out(self, i):
            return self._out[i]

        def eval(self, arg):
            return self._fn(arg)

    return Callback


class _Cache:
    """Last point's values and Jacobian: the solvers ask for f, c, grad and Jacobian separately."""

    def __init__(self, problem: P.Problem):
        self.fun, self.jac, self.hess, _ = _jitted(problem)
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
    hessian: str = "limited-memory",
    options: dict | None = None,
    multipliers: tuple | None = None,
) -> PeerResult:
    """IPOPT from x0 with exact sparse Jacobians and IPOPT's limited-memory quasi-Newton
    Hessian (or, with hessian="exact", the exact Lagrangian Hessian), to its own convergence
    (tol, IPOPT's default 1e-8) or until max_time s of CPU time; `options`: further IPOPT
    options by name.

    On the paper's case the exact Hessian is the slower choice: from start 0 it cycled at
    barrier parameter 2e-2 and 40-44 J for 500 iterations, where the limited-memory Hessian
    reached 10.9 J in as many.

    `multipliers` (lam_eq, lam_in), in jaxwalk's sign convention, warm-start IPOPT at a point
    another solver ended on (`warm_start_init_point`, with a small barrier parameter and bound
    pushes, as IPOPT's documentation advises for a point near a solution): whether IPOPT then
    stops on its own test at the same cost, or goes on lowering it, says whether that point is
    IPOPT's local minimum too."""
    if hessian not in ("exact", "limited-memory"):
        raise ValueError(f"hessian must be 'exact' or 'limited-memory', not {hessian!r}")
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
    j_nz, h_nz = structure(problem, x0)
    j_sp, h_sp = _sparsity(j_nz), _sparsity(h_nz, upper=True)

    base = _callback_base()

    def jacobian(arg):
        g, je, ji = cache.derivatives(np.asarray(arg[0]))
        j = np.concatenate([je, ji], 0)
        if np.any(j[~j_nz]):  # never drop a derivative silently
            raise RuntimeError("a Jacobian entry outside the sparsity found by `structure`")
        return [g.reshape(1, n), _nonzeros(j_sp, j)]

    def values(arg):
        f, ce, ci = cache.values(np.asarray(arg[0]))
        return [f, np.concatenate([ce, ci])]

    def hessian_upper(arg):
        # IPOPT's nlp_hess_l: (x, p, sigma, lam_g) -> upper triangle of the Lagrangian
        # Hessian; casadi's lam_g is jaxwalk's sign convention (L = sigma f + lam_g.g).
        lam = np.asarray(arg[3]).ravel()
        x = jnp.asarray(np.asarray(arg[0], np.float64).ravel())
        h = np.asarray(cache.hess(x, float(arg[2]), lam[:m_eq], lam[m_eq:]))
        return [_nonzeros(h_sp, 0.5 * (h + h.T))]

    class FG(base):
        """(f, g) of x, with its Jacobian as a second callback (casadi asks for it by name)."""

        def has_jacobian(self):
            return True

        def has_jac_sparsity(self, oind, iind):
            return True

        def get_jac_sparsity(self, oind, iind, symmetric):
            return [dense(1, n), j_sp][oind]

        def get_jacobian(self, name, inames, onames, opts):
            # inputs: x, nominal f, nominal g
            self.jac_cb = base(
                name, [dense(n, 1), dense(1, 1), dense(m, 1)], [dense(1, n), j_sp], jacobian, opts
            )
            return self.jac_cb

    fg = FG("jaxwalk_nlp", [dense(n, 1)], [dense(1, 1), dense(m, 1)], values)
    xs = ca.MX.sym("x", n)
    out = fg(xs)
    opts = {
        "ipopt.hessian_approximation": hessian,
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.max_cpu_time": max_time,
        "ipopt.print_level": print_level,
        "print_time": False,
        "ipopt.sb": "yes",
        **{f"ipopt.{k}": v for k, v in (options or {}).items()},
    }
    if multipliers is not None:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-6,
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
            }
        )
    if hessian == "exact":
        hess_in = [dense(n, 1), ca.Sparsity(0, 1), dense(1, 1), dense(m, 1)]
        hess_cb = base("jaxwalk_hess", hess_in, [h_sp], hessian_upper)
        opts["hess_lag"] = hess_cb
    solver = ca.nlpsol("ipopt", "ipopt", {"x": xs, "f": out[0], "g": out[1]}, opts)
    lbg = np.r_[np.zeros(m_eq), np.full(m_in, -np.inf)]
    ubg = np.zeros(m)
    t = time.process_time()
    warm = {}
    if multipliers is not None:
        warm["lam_g0"] = np.concatenate([np.asarray(a, np.float64) for a in multipliers])
    sol = solver(x0=x0, lbg=lbg, ubg=ubg, **warm)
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
