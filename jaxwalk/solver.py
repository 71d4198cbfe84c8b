"""Augmented-Lagrangian NLP solver with linearised-model inner steps, in pure JAX.

Solves::

    minimise f(x)   subject to   c_eq(x) = 0,   c_in(x) <= 0,        x in R^n

by the Powell-Hestenes-Rockafellar augmented Lagrangian (as ALGENCAN, Andreani, Birgin,
Martinez and Schuverdt 2008)::

    psi(x; lam, mu) = f + sum_eq (lam c + mu c^2 / 2)
                        + sum_in (max(0, lam + mu c)^2 - lam^2) / (2 mu)

The outer loop updates the multipliers (lam_eq += mu c_eq, lam_in = max(0, lam_in + mu c_in))
and the penalty (x `penalty_growth` while the complementarity-aware violation did not fall by
`violation_decrease`, until that violation is below min(feas_tol, comp_tol): a point feasible to
feas_tol is not yet complementary, lam_i |c_i| <= comp_tol needs the active rows met to
comp_tol / lam_i, and at a penalty frozen at feas_tol the multipliers creep there by a constant
factor per update; measured on the walking problem, every start stalled at mu = 100 with
complementarity 1e-3, and certifies once mu may grow to 1e4).

Inner steps
-----------
psi is a convex piecewise-quadratic function of the constraint values, and the rows of the
walking problem are stiff (a ZMP row moves by 700 scaled units per radian of a control point),
so a quadratic model of psi with a fixed active set is wrong after a step of 1e-4: rows switch on
inside the step. Each step therefore minimises psi of the *linearised* problem, keeping every
max(0, .) exact (a prox-linear or Gauss-Newton step for a convex composite function)::

    m(p) = phi(P + dP p) + p.B.p / 2 + psi-penalty(c + J p; lam, mu) + nu |p|^2 / 2

where f = phi(P(x)) is the cost written as a convex outer function of smooth inner values (for
jaxwalk: the smoothed positive part of every via-point power; a plain f is the single term
phi(P) = P), B is a dense BFGS approximation of what the linearisation leaves out (the
curvature of P and of the constraints, weighted by their multipliers, with Powell's damping so
that it stays positive definite) and nu a Levenberg-Marquardt damping. m is convex; a few Newton
iterations with backtracking minimise it, each one a Cholesky solve of the 108 x 108 matrix
phi'' dP^T dP + B + mu J_A^T J_A + nu I. The step is taken when psi falls by at least `accept`
of the model's prediction; nu shrinks after good steps and grows after poor or rejected ones.
Measured on the walking problem, this model predicts psi to a few per cent for steps of 1e-2
where the quadratic one is off by a factor of 1e4.

Convergence is a certificate, tested at every multiplier update: max violation <= feas_tol,
max_i lam_i |c_i| / s_c <= comp_tol and ||grad f + J^T lam||_inf / s_d <= stat_tol, with
IPOPT's multiplier scaling (see `jaxwalk.certify`). A start stops there, on its budget of
`max_evals` linearisations, or when it fails (non-finite values at its start, divergence).
Running out of budget is never convergence.

The model of the NLP (`Model`) supplies the linearisation; `dense_model` builds one from any
``fun(x) -> (f, c_eq, c_in)`` with jax.jacfwd (small problems, tests), `problem.nlp_model` the
structured one of the walking problem. Everything is elementwise per start: written for
``jax.vmap`` over many starts inside one jit, each loop trip costs one linearisation of every
start, and a start that fails never affects the others.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

S_MAX = 100.0  # IPOPT's multiplier-scaling threshold


class Model(NamedTuple):
    """A first-order model of an NLP, one start (pure functions; all shapes static).

    The cost is f(x) = phi(P(x)) = sum_i phi_i(P_i(x)), inner values P (any shape) through
    convex scalar functions phi_i.

    linearize: ``x (n,) -> lin``, a pytree with ``lin.f ()``, ``lin.power`` (P),
        ``lin.c_eq (m_eq,)``, ``lin.c_in (m_in,)`` and the derivative data of the others.
    phi: ``P -> (f (), phi'(P), phi''(P))`` (elementwise derivatives, shaped like P).
    jvp: ``(lin, s (n,)) -> (dP, dc_eq, dc_in)``, the linear change of P and c along s.
    vjp: ``(lin, w_cost, w_eq, w_in) -> (n,)``, the gradient of
        ``sum w_cost P + w_eq.c_eq + w_in.c_in``.
    gram: ``(lin, d_cost, d_eq, d_in) -> (n, n)``,
        ``dP^T diag(d_cost) dP + J_eq^T diag(d_eq) J_eq + J_in^T diag(d_in) J_in``.
    """

    linearize: Callable
    phi: Callable
    jvp: Callable
    vjp: Callable
    gram: Callable


class DenseLin(NamedTuple):
    f: jax.Array
    power: jax.Array
    c_eq: jax.Array
    c_in: jax.Array
    grad_f: jax.Array
    j_eq: jax.Array
    j_in: jax.Array


def dense_model(fun: Callable) -> Model:
    """A `Model` from ``fun(x) -> (f, c_eq, c_in)`` with dense Jacobians (jax.jacfwd); the cost
    is one plain term, P = f, phi(P) = P (B learns all of its curvature)."""

    def linearize(x):
        f, ce, ci = fun(x)
        grad_f = jax.grad(lambda x: fun(x)[0])(x)
        je, ji = jax.jacfwd(lambda x: fun(x)[1:])(x)
        ce, ci = jnp.reshape(ce, (-1,)), jnp.reshape(ci, (-1,))
        shape = lambda a, m: jnp.reshape(a, (m.size, x.size))  # noqa: E731
        return DenseLin(f, f, ce, ci, grad_f, shape(je, ce), shape(ji, ci))

    def phi(power):
        return power, jnp.ones_like(power), jnp.zeros_like(power)

    def jvp(lin, s):
        return jnp.dot(lin.grad_f, s), lin.j_eq @ s, lin.j_in @ s

    def vjp(lin, w_cost, w_eq, w_in):
        return w_cost * lin.grad_f + lin.j_eq.T @ w_eq + lin.j_in.T @ w_in

    def gram(lin, d_cost, d_eq, d_in):
        return (
            d_cost * jnp.outer(lin.grad_f, lin.grad_f)
            + lin.j_eq.T @ (d_eq[:, None] * lin.j_eq)
            + lin.j_in.T @ (d_in[:, None] * lin.j_in)
        )

    return Model(linearize, phi, jvp, vjp, gram)


class Settings(NamedTuple):
    """Static settings (plain Python scalars).

    Attributes:
        max_evals: budget: linearisations per start (each loop trip is one).
        max_outer: multiplier updates at most.
        max_inner: steps taken per inner minimisation before the multipliers are updated.
        feas_tol: largest constraint violation allowed (the caller scales the rows).
        stat_tol, comp_tol: stationarity and complementarity tolerances (scaled as in IPOPT).
        inner_tol: first inner tolerance on ||grad psi||_inf; it falls by `inner_tol_decay` at
            every multiplier update, down to stat_tol.
        inner_pred: an inner minimisation also ends when the model predicts a decrease below
            inner_pred * (the inner tolerance) * max(1, |psi|).
        penalty_init: first penalty; 0 chooses it from f and the violation at x0 (ALGENCAN).
        penalty_growth, penalty_max, violation_decrease: the penalty grows by penalty_growth
            (up to penalty_max) when the complementarity-aware violation did not fall below
            violation_decrease times its previous value (0.5 here, ALGENCAN's; the walking
            search's default is `config.Solver.violation_decrease`, 0.9).
        multiplier_max: multipliers are clipped to this size.
        model_iters: Newton iterations on the linearised model per step (at most).
        model_tol: with > 0, those iterations end early once the model is minimised to it
            (`model_step`); 0 (this class's default, the small problems' tests): always
            model_iters. The walking search's default is `config.Solver.model_tol`.
        accept: a step is taken when psi falls by this fraction of the model's prediction.
        damping_init, damping_min, damping_max: the Levenberg-Marquardt damping nu.
        bfgs_init: B starts as bfgs_init * I.
        curvature_max: BFGS pairs that would add more curvature than this are skipped.
        x_max: a start with max|x| beyond this has diverged (failed).
        sqp_rounds: 0 (the default): the augmented Lagrangian above. With R > 0, SQP steps
            (`sqp_step`): every step solves the linearised problem's QP by R rounds of the
            method of multipliers on the model (each a `model_step`), the multipliers follow
            the QP's at every step, and the penalty stays at penalty_init (> 0), which is then
            the QP's and the merit's, until the KKT residual r (violation and stationarity) asks
            for more: it is raised to 1 / r (at most penalty_max) after every step taken. The
            certificate is tested after every step taken; max_inner, max_outer and the
            penalty's growth rule do not apply, except that every max_inner steps taken the
            penalty grows by penalty_growth where r did not fall below violation_decrease
            times its value at the last such check.
    """

    max_evals: int = 400
    max_outer: int = 40
    max_inner: int = 40
    feas_tol: float = 1e-6
    stat_tol: float = 1e-6
    comp_tol: float = 1e-6
    inner_tol: float = 1e-1
    inner_tol_decay: float = 0.1
    inner_pred: float = 1e-4
    penalty_init: float = 0.0
    penalty_growth: float = 10.0
    penalty_max: float = 1e8
    violation_decrease: float = 0.5
    multiplier_max: float = 1e10
    model_iters: int = 5
    model_tol: float = 0.0
    accept: float = 1e-4
    damping_init: float = 1e-4
    damping_min: float = 1e-10
    damping_max: float = 1e12
    bfgs_init: float = 1e-2
    curvature_max: float = 1e5
    x_max: float = 1e8
    sqp_rounds: int = 0


class Result(NamedTuple):
    """Result of one start (``vmap`` adds a batch axis).

    x (n,): final iterate. f (): objective there. lam_eq (m_eq,), lam_in (m_in,): multipliers
    (L = f + lam_eq.c_eq + lam_in.c_in, lam_in >= 0). penalty (): final mu.
    max_violation (), stationarity (), complementarity (): the measures at the last multiplier
    update. converged: the certificate passed. failed: non-finite start or divergence.
    n_evals, n_outer, n_inner: linearisations, multiplier updates, steps taken.
    """

    x: jax.Array
    f: jax.Array
    lam_eq: jax.Array
    lam_in: jax.Array
    penalty: jax.Array
    max_violation: jax.Array
    stationarity: jax.Array
    complementarity: jax.Array
    converged: jax.Array
    failed: jax.Array
    n_evals: jax.Array
    n_outer: jax.Array
    n_inner: jax.Array


class State(NamedTuple):
    """Loop carry of one start."""

    x: jax.Array  # the current iterate
    lin: Any  # its linearisation
    psi: jax.Array  # merit at x for (lam, mu)
    g: jax.Array  # grad psi at x
    p: jax.Array  # pending step: the next trial point is x + p
    pred: jax.Array  # the model's decrease for p
    fresh: jax.Array  # the pending trial is x itself (the start): take it as it is
    lam_eq: jax.Array
    lam_in: jax.Array
    mu: jax.Array
    prev_kkt: jax.Array
    b: jax.Array  # (n, n) BFGS part of the model
    nu: jax.Array  # Levenberg-Marquardt damping
    n_evals: jax.Array
    n_outer: jax.Array
    n_inner: jax.Array
    k_inner: jax.Array  # steps taken in this inner minimisation
    viol: jax.Array
    stat: jax.Array
    comp: jax.Array
    converged: jax.Array
    failed: jax.Array
    done: jax.Array


def merit(f, c_eq, c_in, lam_eq, lam_in, mu):
    """The PHR augmented Lagrangian psi and its weights (d psi / d c_eq, d psi / d c_in)."""
    w_eq = lam_eq + mu * c_eq
    w_in = jnp.maximum(0.0, lam_in + mu * c_in)
    psi = (
        f
        + jnp.sum(lam_eq * c_eq + 0.5 * mu * c_eq * c_eq)
        + jnp.sum(w_in * w_in - lam_in * lam_in) / (2.0 * mu)
    )
    return psi, w_eq, w_in


def _inf(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _finite(*a):
    ok = jnp.asarray(True)
    for v in jax.tree.leaves(a):
        ok = ok & jnp.all(jnp.isfinite(v))
    return ok


def _where(pred, a, b):
    return jax.tree.map(lambda u, v: jnp.where(pred, u, v), a, b)


def scaled_kkt(c_eq, c_in, grad_l, lam_eq, lam_in):
    """(violation, stationarity / s_d, complementarity / s_c) with IPOPT's scalings."""
    viol = jnp.maximum(_inf(c_eq), jnp.max(c_in, initial=0.0))
    n_mult = max(c_eq.size + c_in.size, 1)
    mean = (jnp.sum(jnp.abs(lam_eq)) + jnp.sum(lam_in)) / n_mult
    s_d = jnp.maximum(S_MAX, mean) / S_MAX
    s_c = jnp.maximum(S_MAX, jnp.sum(lam_in) / max(c_in.size, 1)) / S_MAX
    comp = jnp.max(lam_in * jnp.abs(c_in), initial=0.0) / s_c
    return viol, _inf(grad_l) / s_d, comp


def _bfgs(b, s, y, curvature_max):
    """Powell-damped BFGS update of B (stays positive definite). A pair that would add more than
    curvature_max along its direction is skipped: that is a kink of a piecewise-smooth row (the
    virtual floor) or a gradient change nearly orthogonal to the step, not the smooth remainder
    B models, and it would leave B with eigenvalues it never unlearns."""
    bs = b @ s
    sbs = jnp.dot(s, bs)
    sy = jnp.dot(s, y)
    theta = jnp.where(sy >= 0.2 * sbs, 1.0, 0.8 * sbs / jnp.maximum(sbs - sy, 1e-300))
    r = theta * y + (1.0 - theta) * bs
    sr = jnp.dot(s, r)
    # the curvature the update adds along r is |r|^2 / (s.r)
    smooth = jnp.dot(r, r) <= curvature_max * sr
    ok = (sbs > 1e-300) & (sr > 1e-300) & _finite(r) & smooth
    new = b - jnp.outer(bs, bs) / jnp.where(ok, sbs, 1.0) + jnp.outer(r, r) / jnp.where(ok, sr, 1.0)
    new = 0.5 * (new + new.T)
    return jnp.where(ok, new, b)


def _cholesky_solve(h, g):
    """h^-1 g for a symmetric positive definite h."""
    return jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(h), True), g)


# Over lanes (vmap), on CPU one matrix at a time: jaxlib's batched LAPACK kernels (potrf, trsm)
# fan a batch out into the intra-op thread pool they are themselves running on and wait for it,
# so with as many CPU devices as pool threads (2 forced host devices on 2 cores) every thread
# waits and the solve deadlocks (seen in jaxlib 0.10.2). It costs nothing measurable here: the
# Cholesky is 0.06 ms of a lane's ~17 ms loop trip (results/bench/trip.json). Elsewhere (GPU)
# the batched kernel.
_cholesky_solve_lanewise = jax.custom_batching.sequential_vmap(_cholesky_solve)


def _spd_solve(h, g):
    if jax.default_backend() == "cpu":
        return _cholesky_solve_lanewise(h, g)
    return _cholesky_solve(h, g)


def model_value(model: Model, lin, p, b, lam_eq, lam_in, mu):
    """m(p) without the damping term: psi of the linearised problem plus p.B.p / 2."""
    dp, de, di = model.jvp(lin, p)
    f = model.phi(lin.power + dp)[0]
    psi = merit(f, lin.c_eq + de, lin.c_in + di, lam_eq, lam_in, mu)[0]
    return psi + 0.5 * jnp.dot(p, b @ p)


def model_step(model: Model, lin, b, lam_eq, lam_in, mu, nu, iters: int, tol: float = 0.0):
    """Minimise the linearised model m(p) + nu |p|^2 / 2 from p = 0 (m is convex).

    Semismooth Newton iterations: each solves with the active set and phi'' at the current p,
    then finds the minimum of the model along the direction exactly (the model restricted to a
    line is a convex function of one variable whose pieces are known once the direction's
    linear change is: bisection on its derivative, elementwise arithmetic only).

    `iters` iterations, or with tol > 0 fewer: the iterations end once one took the whole
    Newton step (t = 1) without changing the active set and its Newton decrement -grad.d was
    at most tol times the first one's (the model is then minimised to about tol^2 of its
    first decrement: the rest of m is smooth, and Newton converges quadratically on it).
    Each iteration forms and factors the 108 x 108 Gram matrix, most of a step's cost.

    Returns the step p and the predicted decrease m(0) - m(p) (without the damping term).
    """
    n = b.shape[0]
    eye = jnp.eye(n, dtype=b.dtype)
    zero = jnp.zeros((n,), b.dtype)
    m0 = model_value(model, lin, zero, b, lam_eq, lam_in, mu)

    def newton(p):  # one iteration: the new p, its decrement -grad.d, whether it may be the last
        dp, de, di = model.jvp(lin, p)
        pw, ce, ci = lin.power + dp, lin.c_eq + de, lin.c_in + di
        _, d1, d2 = model.phi(pw)
        w_eq = lam_eq + mu * ce
        w_in = jnp.maximum(0.0, lam_in + mu * ci)
        grad = model.vjp(lin, d1, w_eq, w_in) + b @ p + nu * p
        d_in = jnp.where(lam_in + mu * ci > 0, mu, 0.0)
        h = model.gram(lin, d2, jnp.full_like(ce, mu), d_in) + b + nu * eye
        d = -_spd_solve(0.5 * (h + h.T), grad)
        d = jnp.where(_finite(d), d, -grad / jnp.maximum(nu, 1.0))
        # exact line search on [0, 1]: the derivative of the model along d is increasing
        xp, xe, xi = model.jvp(lin, d)
        bd, bp = b @ d, b @ p
        dd, dpd = jnp.dot(d, bd) + nu * jnp.dot(d, d), jnp.dot(d, bp) + nu * jnp.dot(d, p)

        def slope(t):
            d1t = model.phi(pw + t * xp)[1]
            we = lam_eq + mu * (ce + t * xe)
            wi = jnp.maximum(0.0, lam_in + mu * (ci + t * xi))
            return jnp.sum(d1t * xp) + jnp.dot(we, xe) + jnp.dot(wi, xi) + dpd + t * dd

        def bisect(bounds, _):
            lo, hi = bounds
            mid = 0.5 * (lo + hi)
            up = slope(mid) > 0
            return (jnp.where(up, lo, mid), jnp.where(up, mid, hi)), None

        one = jnp.asarray(1.0, b.dtype)
        (lo, _), _ = jax.lax.scan(bisect, (jnp.zeros_like(one), one), None, length=30)
        full = slope(one) <= 0
        t = jnp.where(full, one, lo)
        t = jnp.where(jnp.dot(grad, d) < 0, t, 0.0)
        same = jnp.all((lam_in + mu * (ci + xi) > 0) == (d_in > 0))
        return p + t * d, -jnp.dot(grad, d), full & same

    if tol <= 0:  # every iteration (the default: this code's results were computed so)
        p = jax.lax.scan(lambda p, _: (newton(p)[0], None), zero, None, length=iters)[0]
    else:

        def cond(c):
            return (c[1] < iters) & ~c[3]

        def body(c):
            p, k, dec0, _ = c
            p, dec, last = newton(p)
            dec0 = jnp.where(k == 0, dec, dec0)
            return p, k + 1, dec0, last & (dec <= tol * dec0)

        start = (zero, jnp.asarray(0), jnp.zeros((), b.dtype), jnp.asarray(False))
        p = jax.lax.while_loop(cond, body, start)[0]
    pred = m0 - model_value(model, lin, p, b, lam_eq, lam_in, mu)
    return p, pred


def sqp_step(model: Model, lin, b, lam_eq, lam_in, mu, nu, s: Settings):
    """The SQP step at lin: the QP  min phi(P + dP p) + p.B.p / 2 + nu |p|^2 / 2  subject to the
    linearised rows  c_eq + J_eq p = 0,  c_in + J_in p <= 0,  by s.sqp_rounds rounds of the
    method of multipliers from (lam_eq, lam_in) with the penalty mu (each round one
    `model_step`, then v = v + mu (c + J p), clipped at 0 for the inequalities).

    The last round's p minimises the model of psi(.; v, mu) exactly, for the multipliers v it
    was computed with (at a QP solution they are its own: then p is the QP's step for any mu),
    so its predicted decrease of that merit is >= 0. Returns (p, pred, v_eq, v_in): v, the
    multipliers the merit of this step uses."""
    v_eq, v_in = lam_eq, lam_in
    p, pred = model_step(model, lin, b, v_eq, v_in, mu, nu, s.model_iters, s.model_tol)
    for _ in range(s.sqp_rounds - 1):
        _, de, di = model.jvp(lin, p)
        v_eq = jnp.clip(v_eq + mu * (lin.c_eq + de), -s.multiplier_max, s.multiplier_max)
        v_in = jnp.clip(v_in + mu * (lin.c_in + di), 0.0, s.multiplier_max)
        p, pred = model_step(model, lin, b, v_eq, v_in, mu, nu, s.model_iters, s.model_tol)
    return p, pred, v_eq, v_in


def init(
    model: Model, x0, settings: Settings = Settings(), multipliers: tuple | None = None
) -> State:
    """The loop state before the first linearisation (one start; vmappable).

    `multipliers` (lam_eq, lam_in, mu) warm-start the augmented Lagrangian at a point another
    run or solver ended on (signs as in `Result`; mu > 0 the first penalty). With none, the
    multipliers start at zero, and the first inner problems minimise the cost under a small
    penalty only: they leave the neighbourhood of a minimum the start may already be at (SLSQP's
    points of the paper case were left by 0.2 rad). With a minimum's own multipliers, psi's
    gradient vanishes there and the first multiplier update certifies it or polishes it in place.
    """
    s = settings
    x0 = jnp.asarray(x0)
    dtype = x0.dtype
    lin0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(model.linearize, x0))
    m_eq, m_in = lin0.c_eq.shape[0], lin0.c_in.shape[0]
    n = x0.shape[0]
    sc = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    i0 = jnp.asarray(0, jnp.int32)
    if multipliers is None:
        lam_eq, lam_in, mu = jnp.zeros((m_eq,), dtype), jnp.zeros((m_in,), dtype), s.penalty_init
    else:
        lam_eq, lam_in, mu = multipliers
        lam_eq = jnp.clip(jnp.asarray(lam_eq, dtype), -s.multiplier_max, s.multiplier_max)
        lam_in = jnp.clip(jnp.asarray(lam_in, dtype), 0.0, s.multiplier_max)
    return State(
        x=x0,
        lin=lin0,
        psi=sc(jnp.inf),
        g=jnp.zeros_like(x0),
        p=jnp.zeros_like(x0),
        pred=sc(1.0),
        fresh=jnp.asarray(True),
        lam_eq=lam_eq,
        lam_in=lam_in,
        mu=sc(mu),
        prev_kkt=sc(jnp.inf),
        b=s.bfgs_init * jnp.eye(n, dtype=dtype),
        nu=sc(s.damping_init),
        n_evals=i0,
        n_outer=i0,
        n_inner=i0,
        k_inner=i0,
        viol=sc(jnp.inf),
        stat=sc(jnp.inf),
        comp=sc(jnp.inf),
        converged=jnp.asarray(False),
        failed=jnp.asarray(False),
        done=jnp.asarray(False),
    )


def _step(model: Model, s: Settings, c: State) -> State:
    """One loop trip: linearise the trial point, take it or not, update the multipliers at the
    end of an inner minimisation, and solve the linearised model for the next step."""
    dtype = c.x.dtype
    x_t = c.x + c.p
    lin_t = model.linearize(x_t)
    finite = _finite(lin_t.f, lin_t.c_eq, lin_t.c_in)
    first = c.n_evals == 0
    # the first penalty: ALGENCAN's rule from f and the violation at x0, where the settings ask
    # for it (penalty_init 0) and no warm start gave one. With penalty_init > 0 the test is the
    # constant it always was: a traced test of c.mu there changed how XLA compiled the step, and
    # with it the last bits of the cold starts' arithmetic and the minima some of them reached
    ce0, ci0 = lin_t.c_eq, lin_t.c_in
    viol2 = 0.5 * (jnp.sum(ce0 * ce0) + jnp.sum(jnp.maximum(ci0, 0.0) ** 2))
    mu0 = jnp.clip(10.0 * jnp.maximum(1.0, jnp.abs(lin_t.f)) / jnp.maximum(1.0, viol2), 1e-8, 1e8)
    rule = first & (s.penalty_init <= 0)
    if s.penalty_init <= 0:
        rule = rule & (c.mu <= 0)
    mu = jnp.where(rule, mu0, c.mu).astype(dtype)
    psi_t, w_eq_t, w_in_t = merit(lin_t.f, lin_t.c_eq, lin_t.c_in, c.lam_eq, c.lam_in, mu)
    rho = (c.psi - psi_t) / jnp.maximum(c.pred, 1e-300)
    good = finite & (c.fresh | (rho >= s.accept))
    diverged = good & (_inf(x_t) > s.x_max)  # failed; x stays at its last iterate
    accept = good & ~diverged
    taken = accept & ~c.fresh
    failed_now = c.fresh & ~finite  # the start itself cannot be evaluated

    # BFGS pair: the change of the gradient with every weight held at x (the multipliers, the
    # penalty's max(0, lam + mu c) and the cost's phi'): what the linearisation leaves out
    _, w_eq_x, w_in_x = merit(c.lin.f, c.lin.c_eq, c.lin.c_in, c.lam_eq, c.lam_in, mu)
    u_x = model.phi(c.lin.power)[1]
    y = model.vjp(lin_t, u_x, w_eq_x, w_in_x) - c.g
    b = jnp.where(taken, _bfgs(c.b, c.p, y, s.curvature_max), c.b)

    # the current point
    x = jnp.where(accept, x_t, c.x)
    lin = _where(accept, lin_t, c.lin)
    u = model.phi(lin.power)[1]
    _, w_eq, w_in = merit(lin.f, lin.c_eq, lin.c_in, c.lam_eq, c.lam_in, mu)
    g = model.vjp(lin, u, w_eq, w_in)
    psi = jnp.where(accept, psi_t, c.psi)

    # end of an inner minimisation: small gradient, step budget, or no model decrease left
    k_inner = jnp.where(taken, c.k_inner + 1, c.k_inner)
    inner_tol = jnp.maximum(
        s.stat_tol, s.inner_tol * jnp.power(jnp.asarray(s.inner_tol_decay, dtype), c.n_outer)
    )
    # nothing left to try at x: the damping is at its cap, or the model found no decrease at all
    no_step = c.pred <= 1e-15 * jnp.maximum(1.0, jnp.abs(c.psi))
    stalled = ~accept & ~c.fresh & ((c.nu >= s.damping_max) | no_step)
    # the model predicted (almost) no decrease for the step just taken: psi is minimised up to
    # what the stiff rows allow (their residual gradient is the multipliers' business)
    flat = c.pred <= inner_tol * s.inner_pred * jnp.maximum(1.0, jnp.abs(c.psi))
    small = (_inf(g) <= inner_tol) | flat | (k_inner >= s.max_inner)
    inner_done = (taken & small) | stalled
    sqp = s.sqp_rounds > 0
    if sqp:  # every step taken ends a (one-step) inner minimisation: test it, update lam
        inner_done = taken

    # multiplier and penalty update (the new multipliers are the weights at x)
    lam_eq_new = jnp.clip(w_eq, -s.multiplier_max, s.multiplier_max)
    lam_in_new = jnp.clip(w_in, 0.0, s.multiplier_max)
    viol, stat, comp = scaled_kkt(lin.c_eq, lin.c_in, g, lam_eq_new, lam_in_new)
    kkt = jnp.maximum(_inf(lin.c_eq), _inf(jnp.maximum(lin.c_in, -c.lam_in / mu)))
    certified = (viol <= s.feas_tol) & (stat <= s.stat_tol) & (comp <= s.comp_tol)
    grow = (kkt > min(s.feas_tol, s.comp_tol)) & (kkt > s.violation_decrease * c.prev_kkt)
    mu_new = jnp.where(grow, jnp.minimum(mu * s.penalty_growth, s.penalty_max), mu)
    if sqp:
        # the penalty follows the KKT residual r as 1 / r (never falling): the QP's
        # stabilisation 1 / mu vanishes as the point converges (Wright's stabilised SQP), and
        # with it the linear rate a fixed penalty leaves the multipliers converging at. Where
        # r stalls (measured on the paper case: 6 of 64 starts crawled for 800 steps at
        # r ~ 0.1 with mu ~ 50), every max_inner steps taken the penalty grows as the
        # augmented Lagrangian's does unless r fell below violation_decrease times its value
        # at the last such check (kept in prev_kkt)
        r = jnp.maximum(kkt, stat)
        window = k_inner >= s.max_inner
        stuck = window & (r > min(s.feas_tol, s.comp_tol)) & (r > s.violation_decrease * c.prev_kkt)
        mu_new = jnp.where(stuck, jnp.minimum(mu * s.penalty_growth, s.penalty_max), mu)
        mu_new = jnp.maximum(mu_new, jnp.minimum(s.penalty_max, 1.0 / r))
    upd = inner_done & ~certified
    # at a certified point the new multipliers are the ones that certify it: keep them too
    lam_eq = jnp.where(inner_done, lam_eq_new, c.lam_eq)
    lam_in = jnp.where(inner_done, lam_in_new, c.lam_in)
    mu = jnp.where(upd, mu_new, mu)
    psi_u, w_eq_u, w_in_u = merit(lin.f, lin.c_eq, lin.c_in, lam_eq, lam_in, mu)
    psi = jnp.where(upd, psi_u, psi)
    g = jnp.where(upd, model.vjp(lin, u, w_eq_u, w_in_u), g)

    # damping: shrink after a step the model predicted well, grow after a poor or rejected one
    nu = jnp.where(
        taken,
        jnp.where(rho > 0.75, c.nu / 3.0, jnp.where(rho < 0.25, c.nu * 2.0, c.nu)),
        jnp.where(c.fresh, c.nu, c.nu * 4.0),
    )
    if not sqp:
        nu = jnp.where(upd, jnp.maximum(nu, s.damping_init), nu)  # a new merit: start afresh
    nu = jnp.clip(nu, s.damping_min, s.damping_max).astype(dtype)
    if sqp:
        # the next step's QP from the multipliers just updated; its merit is psi(.; v, mu),
        # which holds at x only now: psi and its gradient there again. A certified point
        # keeps the multipliers that certified it.
        p, pred, v_eq, v_in = sqp_step(model, lin, b, lam_eq, lam_in, mu, nu, s)
        keep = certified & inner_done
        lam_eq, lam_in = jnp.where(keep, lam_eq, v_eq), jnp.where(keep, lam_in, v_in)
        psi, w_eq_v, w_in_v = merit(lin.f, lin.c_eq, lin.c_in, lam_eq, lam_in, mu)
        g = model.vjp(lin, u, w_eq_v, w_in_v)
        stalled_now = stalled  # nothing left to try at x: that start is done
    else:
        p, pred = model_step(model, lin, b, lam_eq, lam_in, mu, nu, s.model_iters, s.model_tol)

    n_outer = c.n_outer + jnp.where(upd, 1, 0)
    failed = c.failed | failed_now | diverged
    nxt = c._replace(
        x=x,
        lin=lin,
        psi=psi,
        g=g,
        p=p,
        pred=pred,
        fresh=jnp.asarray(False),
        lam_eq=lam_eq,
        lam_in=lam_in,
        mu=mu,
        prev_kkt=jnp.where(upd & window, r, c.prev_kkt) if sqp else jnp.where(upd, kkt, c.prev_kkt),
        b=b,
        nu=nu,
        n_evals=c.n_evals + 1,
        n_outer=n_outer,
        n_inner=c.n_inner + jnp.where(taken, 1, 0),
        k_inner=jnp.where(upd & window, 0, k_inner) if sqp else jnp.where(upd, 0, k_inner),
        viol=jnp.where(inner_done, viol, c.viol),
        stat=jnp.where(inner_done, stat, c.stat),
        comp=jnp.where(inner_done, comp, c.comp),
        converged=c.converged | (certified & inner_done),
        failed=failed,
    )
    done = nxt.converged | failed | (nxt.n_evals >= s.max_evals)
    if sqp:
        done = done | stalled_now
    else:
        done = done | (nxt.n_outer >= s.max_outer)
    return nxt._replace(done=done)


def resume(model: Model, state: State, until, settings: Settings = Settings()) -> State:
    """Run from `state` until the start is done or has used `until` linearisations."""

    def cond(c):
        return ~c.done & (c.n_evals < until)

    return jax.lax.while_loop(cond, lambda c: _step(model, settings, c), state)


def minimize(
    model: Model, x0, settings: Settings = Settings(), multipliers: tuple | None = None
) -> Result:
    """Solve from x0 to the certificate or the budget (one start; vmap for many);
    `multipliers` (lam_eq, lam_in, mu) warm-start it (`init`)."""
    state = init(model, x0, settings, multipliers)
    return result(resume(model, state, settings.max_evals, settings))


def result(c: State) -> Result:
    """The `Result` of a finished or interrupted solve."""
    return Result(
        x=c.x,
        f=c.lin.f,
        lam_eq=c.lam_eq,
        lam_in=c.lam_in,
        penalty=c.mu,
        max_violation=c.viol,
        stationarity=c.stat,
        complementarity=c.comp,
        converged=c.converged,
        failed=c.failed,
        n_evals=c.n_evals,
        n_outer=c.n_outer,
        n_inner=c.n_inner,
    )
