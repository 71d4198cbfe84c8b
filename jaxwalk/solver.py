"""Augmented-Lagrangian (PHR) nonlinear-programming solver in pure JAX.

Solves::

    minimise f(x)   subject to   c_eq(x) = 0,   c_in(x) <= 0,        x in R^n

with the Powell-Hestenes-Rockafellar augmented Lagrangian

    L_A(x; lam, mu) = f + lam_eq.c_eq + (mu/2)|c_eq|^2
                      + (1/(2 mu)) sum_i (max(0, lam_in_i + mu c_in_i)^2 - lam_in_i^2)

(see :func:`augmented_lagrangian`).  An outer loop updates the multipliers
(``lam_eq += mu c_eq``, ``lam_in = max(0, lam_in + mu c_in)``) and the penalty
``mu``; an inner loop minimises ``L_A`` over ``x`` with L-BFGS.

:func:`al_minimize` is written for ``jax.vmap`` over many independent starts
inside a single ``jax.jit``: static shapes, no Python control flow on traced
values, no host callbacks, nothing reduces across starts (every test that stops a
loop is per start; under ``vmap`` a ``while_loop`` runs until every start is
done and finished starts are frozen by ``select``).  ``settings`` must be a
static (hashable) argument.

Inner minimiser: choice and measurements
----------------------------------------
Three inner minimisers are implemented (``ALSettings.inner``):

``"lbfgs_wolfe"`` (default)
    The L-BFGS direction and memory of ``optax.scale_by_lbfgs`` driven by a
    weak-Wolfe line search (Armijo + curvature, expansion/bisection with
    quadratic back-off) that is written as a *flat state machine*: the whole
    solver (outer and inner iterations and every line-search trial) is ONE
    ``lax.while_loop`` whose body evaluates ``value_and_grad`` of the merit
    exactly once.  So ``fun`` (and its gradient) is traced once, each loop
    trip costs one batched evaluation, and under ``vmap`` the cost of a batch is
    ``max over starts of (evaluations of that start)``.  The constraint values
    needed for the multiplier update come out of the same evaluation as ``aux``.
``"optax_zoom"``
    ``optax.lbfgs()`` as shipped (zoom line search, strong Wolfe), in a nested
    outer/inner ``while_loop``.  The value and gradient that the line search
    stores in its state are reused for the next iteration (read with
    ``optax.tree.get``; see the caveat below about
    ``optax.value_and_grad_from_state``).
``"optax_backtracking"``
    ``optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(
    max_backtracking_steps=max_linesearch, store_grad=True))`` (Armijo only),
    same nesting.

Measured on this project's CPU machine, float64, the problems of
``tests/test_solver.py`` (3 starts each), ``max_outer=30, max_inner=100``,
``feas_tol = stat_tol = 1e-6``, other settings default.  Each cell is
``solo / vmap (it)``: "solo" = evaluations of ``fun`` summed over the 3 starts
each solved alone; "vmap" = batched evaluations of ``fun`` executed by
``jit(vmap(al_minimize))`` over the 3 starts together (this is the run time);
"it" = accepted inner iterations summed over the starts.  Evaluations were
counted with a ``jax.debug.callback`` inside ``fun`` (benchmark script, not part
of the package); every run reached the known optimum::

    problem       lbfgs_wolfe        optax_zoom          optax_backtracking
    hs6            209 /  84 (152)    273 / 378 (122)    1735 / 2458 (488)
    hs7             93 /  34  (66)    148 / 106  (65)     477 /  197 (203)
    hs21           140 /  59  (57)    188 / 280  (55)     395 /  671 (143)
    hs35            72 /  29  (47)    166 / 120  (70)     448 /  175 (207)
    hs71           292 / 109 (209)    786 / 682 (435)    1564 / 1003 (731)
    qp             231 /  90 (182)    335 / 258 (213)     651 /  283 (323)
    rosen_disk     132 /  51  (83)    201 / 198  (92)     595 /  258 (244)
    projection     291 / 120 (222)    325 / 360 (161)     847 /  709 (419)
    TOTAL         1460 / 576         2422 / 2382         6712 / 5754
    TOTAL, tols 1e-3: 954 / 383       1309 / 1880         3936 / 4221

Larger synthetic problem (n=100, m_eq=24 nearly linear equalities, m_in=4000
nonlinear inequalities, nonconvex objective, 100 starts, default settings):
batched evaluations 154 (lbfgs_wolfe), 558 (optax_zoom), 574
(optax_backtracking); largest per-start count 154 / 170 / 334; CPU wall time
about 2.5 s for lbfgs_wolfe against about 50 s for optax_zoom.  With 500 starts
lbfgs_wolfe converged on all of them, at most 154 evaluations per start, 24-32 s
on this shared 2-core CPU (of which about 14 s is the 154 batched
``value_and_grad`` evaluations themselves).

Ablations of lbfgs_wolfe (same table, tol 1e-6, TOTAL solo / vmap): defaults
1460 / 576; without the inner-tolerance schedule (``inner_tol_init=0``) 1903 /
748; resetting the L-BFGS memory at every multiplier update
(``keep_memory=False``) 1915 / 703.

Choice: ``"lbfgs_wolfe"``, because it needs the fewest ``fun`` evaluations both
per start and -- by a wider margin -- under ``vmap``, which is the real use.
Reasons for the gap under vmap (verified by counting callbacks):

* ``optax.scale_by_zoom_linesearch`` calls ``value_and_grad`` in both branches
  of a ``lax.cond`` (search-interval vs zoom); with a batched predicate ``vmap``
  turns the cond into a ``select`` and both branches run: two evaluations per
  line-search step, and two traced copies of the gradient.
* ``optax.value_and_grad_from_state`` uses a ``lax.cond`` on "is the stored
  value finite"; under ``vmap`` it evaluates ``value_and_grad`` every iteration
  (no reuse) and adds a third traced copy.  We therefore read the stored
  value/grad directly and never use it inside the vmapped solver.
* Nested loops under ``vmap`` pay ``sum over outer iterations of max over
  starts`` inner steps, and every line search pays the slowest start's number
  of trials; the flat loop pays only ``max over starts of total evaluations``.
* The nested variants need two extra evaluations per outer iteration (one at
  the end of the inner loop for ``c(x)``, one at the start for the new merit);
  the flat loop needs one (the constraint values come with the last accepted
  line-search point).

Warm start across outer iterations: ``x`` is kept; with ``keep_memory=True``
(default) the L-BFGS curvature pairs are also kept after a multiplier update that
left the penalty unchanged (the pairs approximate the Hessian of the previous
merit, which differs little); only the stored "previous gradient" is replaced by
the gradient of the new merit at the same ``x``, so the next pair is consistent.
When the penalty grew (the merit's curvature jumps), or with
``keep_memory=False``, the memory is reset and the first step uses the last
accepted ``s.y/y.y`` as scaling.  The nested optax variants restart the
optimiser state at every outer iteration.

Convergence test (after each inner minimisation, at its final ``x``):

* ``max_violation = max(max|c_eq|, max(0, max c_in)) <= feas_tol`` and the
  complementarity-aware violation
  ``kkt_violation = max(max|c_eq|, max_i |max(c_in_i, -lam_in_i/mu)|) <=
  feas_tol`` (so an inequality with a positive multiplier must be nearly
  active), and
* ``stationarity <= stat_tol`` with ``stationarity = ||grad_x(f + lam.c)||_inf
  / max(1, |f|)`` evaluated with the *updated* multipliers.  For the PHR merit
  this is exactly the inf-norm of the merit gradient at the end of the inner
  loop (the updated multipliers are the weights of the merit gradient), so it
  costs nothing.  The division by ``max(1, |f|)`` makes the test relative for
  large objectives and absolute for small ones.

The division by ``max(1, |f|)`` means that an objective with a large constant
offset loosens the test (HS21, ``f* = -99.96``, is solved only to about
``stat_tol * 100`` in absolute gradient); shift such objectives or tighten
``stat_tol``.

The inner loop stops when ``||grad L_A||_inf <= tol_k * max(1, |f|)`` with
``tol_k = max(stat_tol, inner_tol_init * inner_tol_decay**k)`` (``k`` = outer
iterations done; defaults ``1e-2 * 0.1**k``: looser solves while the
multipliers are still poor), after ``max_inner`` accepted steps, after
``stall_iters`` consecutive accepted steps without progress beyond rounding
(``stall_tol``), or when no descent is possible (line search fails along the
scaled steepest-descent direction).  The penalty is multiplied by
``penalty_growth`` (capped at ``penalty_max``) when ``kkt_violation > feas_tol``
and it did not shrink below ``violation_decrease`` times its previous value.
``max_fun_evals`` bounds the work of a start; under ``vmap`` the batch runs as
long as its slowest start, so a cap bounds the run time.

Robustness: a line-search trial whose ``f``, constraints or gradient are
NaN/inf is rejected like one that increases the merit (the step is shrunk), so a
start can back away from a region where ``fun`` is undefined.  A start is marked
``failed`` (and frozen at its last finite accepted iterate) when the merit or
its gradient is non-finite at an accepted point (at ``x0`` or after a multiplier
update), when every trial of a steepest-descent line search was non-finite, or
when ``max|x| > x_max`` (divergence).  A failed start never affects the others
(all arithmetic is per start).

Precision: the working dtype is that of ``x0``; float32 works.  Its merit
values resolve only about 7 digits, so the line search also accepts
approximate-Wolfe steps (``ls_ftol``) and the inner loop stops on stalls
(``stall_tol``, ``stall_iters``).  Measured in float32 with tolerances 1e-3: 966
evaluations in total on the test problems (float64: 954), and the 500-start
synthetic problem converged everywhere with at most 158 evaluations.
Tolerances near float32 rounding (1e-6) are mostly unreachable: such starts end
with ``converged=False`` through the stall, step-resolution and
``max_stuck_outer`` tests (on average 50-320 evaluations per start, solo, on the test
problems); at that noise floor a vmapped run may take a different path from the
same start solved alone (one took about 800 evaluations).  The settings
``keep_memory``, ``wolfe_c2``, ``ls_expand``, ``ls_ftol``, ``stall_*`` and
``max_stuck_outer`` apply to ``lbfgs_wolfe`` only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

__all__ = [
    "ALSettings",
    "ALResult",
    "ALState",
    "augmented_lagrangian",
    "al_init",
    "al_minimize",
    "al_result",
    "al_resume",
    "max_violation",
]

_INNER_CHOICES = ("lbfgs_wolfe", "optax_zoom", "optax_backtracking")


class ALSettings(NamedTuple):
    """Static settings of :func:`al_minimize` (all plain Python scalars).

    Attributes:
        max_outer: Maximum number of multiplier/penalty updates.
        max_inner: Maximum number of accepted inner (L-BFGS) iterations per outer
            iteration.
        penalty_init: Initial penalty ``mu``.
        penalty_growth: Factor applied to ``mu`` when the violation did not shrink
            enough.
        penalty_max: Upper bound on ``mu``.
        feas_tol: Tolerance on the (complementarity-aware) maximum constraint
            violation; constraints are assumed scaled by the caller.
        stat_tol: Tolerance on ``||grad_x(f + lam.c)||_inf / max(1, |f|)``.
        violation_decrease: The penalty grows unless the violation decreased by
            at least this factor since the previous outer iteration.
        multiplier_max: Multipliers are clipped to ``[-multiplier_max,
            multiplier_max]`` (inequalities to ``[0, multiplier_max]``).
        inner: Inner minimiser, one of ``"lbfgs_wolfe"`` (default, flat single
            loop), ``"optax_zoom"``, ``"optax_backtracking"``.  See the module
            docstring for the measured comparison.
        memory_size: L-BFGS memory (number of curvature pairs).
        keep_memory: Keep the L-BFGS pairs across multiplier updates that left the
            penalty unchanged (``lbfgs_wolfe`` only); otherwise reset them.
        max_linesearch: Maximum trials per line search.
        armijo_c1: Sufficient-decrease constant.
        wolfe_c2: Curvature constant of the weak Wolfe condition
            (``lbfgs_wolfe`` only).
        ls_expand: Step expansion factor while the curvature condition fails and
            no upper bracket is known (``lbfgs_wolfe`` only).
        inner_tol_init: Initial inner gradient tolerance (relative, as
            ``stat_tol``); the tolerance used at outer iteration ``k`` is
            ``max(stat_tol, inner_tol_init * inner_tol_decay**k)``.
        inner_tol_decay: See ``inner_tol_init``.
        x_max: A start with ``max|x| > x_max`` is declared diverged (failed).
        stall_tol: An accepted step makes progress when it lowers the best merit
            value of the current inner loop by more than ``stall_tol * max(1,
            |merit|)`` (0: ``10 * eps`` of the working dtype) or halves the best
            gradient norm.
        stall_iters: The inner loop stops after this many consecutive accepted
            steps without progress (rounding-level noise floor reached).
        max_stuck_outer: Give up (not converged) after this many consecutive outer
            iterations whose inner loop accepted no step although the gradient was
            not small (the line search cannot move ``x``; only the multipliers and
            the penalty would change; typically a tolerance below the resolution
            of the working dtype).
        ls_ftol: Approximate-Wolfe tolerance (Hager-Zhang): a trial whose merit
            exceeds the current one by at most ``ls_ftol * max(1, |merit|)``
            (0: ``100 * eps``) passes the decrease test if its slope is at most
            ``0.8 |slope0|``, so the line search still works when merit
            differences are at rounding level (float32).
        max_fun_evals: Hard cap on evaluations of ``fun`` per start (0: no cap
            beyond the one implied by the other limits).
    """

    max_outer: int = 30
    max_inner: int = 100
    penalty_init: float = 10.0
    penalty_growth: float = 5.0
    penalty_max: float = 1e6
    feas_tol: float = 1e-3
    stat_tol: float = 1e-3
    violation_decrease: float = 0.25
    multiplier_max: float = 1e8
    inner: str = "lbfgs_wolfe"
    memory_size: int = 10
    keep_memory: bool = True
    max_linesearch: int = 20
    armijo_c1: float = 1e-4
    wolfe_c2: float = 0.9
    ls_expand: float = 4.0
    inner_tol_init: float = 1e-2
    inner_tol_decay: float = 0.1
    x_max: float = 1e8
    stall_tol: float = 0.0
    stall_iters: int = 5
    max_stuck_outer: int = 3
    ls_ftol: float = 0.0
    max_fun_evals: int = 0


class ALResult(NamedTuple):
    """Result of :func:`al_minimize` (shapes for one start; ``vmap`` adds a batch axis).

    Attributes:
        x: ``(n,)`` final iterate (last finite accepted iterate if failed).
        f: ``()`` objective at ``x``.
        max_violation: ``()`` ``max(max|c_eq|, max(0, max c_in))`` at ``x``.
        kkt_violation: ``()`` complementarity-aware violation
            ``max(max|c_eq|, max|max(c_in, -lam_in_prev/mu)|)`` at the last outer
            update.
        lam_eq: ``(m_eq,)`` equality multipliers (sign convention ``f + lam.c``).
        lam_in: ``(m_in,)`` inequality multipliers, ``>= 0``.
        penalty: ``()`` final penalty ``mu``.
        converged: ``()`` bool, feasibility and stationarity tests passed.
        failed: ``()`` bool, NaN/inf at an accepted point or divergence.
        n_outer: ``()`` int, outer (multiplier) updates performed.
        n_inner: ``()`` int, total accepted inner iterations.
        n_fun_evals: ``()`` int, evaluations of ``fun`` by this start (each one
            with its gradient).
        stationarity: ``()`` ``||grad_x(f + lam.c)||_inf / max(1, |f|)`` at the
            last outer update.
    """

    x: jax.Array
    f: jax.Array
    max_violation: jax.Array
    kkt_violation: jax.Array
    lam_eq: jax.Array
    lam_in: jax.Array
    penalty: jax.Array
    converged: jax.Array
    failed: jax.Array
    n_outer: jax.Array
    n_inner: jax.Array
    n_fun_evals: jax.Array
    stationarity: jax.Array


ALState = ALResult
"""Alias of :class:`ALResult`."""

FunType = Callable[[jax.Array, Any], tuple[jax.Array, jax.Array, jax.Array]]


def augmented_lagrangian(
    f: jax.Array,
    c_eq: jax.Array,
    c_in: jax.Array,
    lam_eq: jax.Array,
    lam_in: jax.Array,
    penalty: jax.Array | float,
) -> jax.Array:
    """PHR augmented Lagrangian.

    ``f + lam_eq.c_eq + (mu/2)|c_eq|^2 + (1/(2 mu)) sum(max(0, lam_in + mu c_in)^2 - lam_in^2)``.

    Its gradient with respect to ``c_eq`` is ``lam_eq + mu c_eq`` and with respect
    to ``c_in`` is ``max(0, lam_in + mu c_in)``: the first-order multiplier
    estimates.

    Args:
        f: ``()`` objective.
        c_eq: ``(m_eq,)`` equality constraints (``= 0``).
        c_in: ``(m_in,)`` inequality constraints (``<= 0``).
        lam_eq: ``(m_eq,)`` equality multipliers.
        lam_in: ``(m_in,)`` inequality multipliers (``>= 0``).
        penalty: ``()`` penalty ``mu > 0``.

    Returns:
        ``()`` merit value.
    """
    mu = penalty
    eq = jnp.sum(lam_eq * c_eq) + 0.5 * mu * jnp.sum(c_eq * c_eq)
    s = jnp.maximum(0.0, lam_in + mu * c_in)
    ineq = jnp.sum((s - lam_in) * (s + lam_in)) / (2.0 * mu)
    return f + eq + ineq


def max_violation(c_eq: jax.Array, c_in: jax.Array) -> jax.Array:
    """Maximum constraint violation ``max(max|c_eq|, max(0, max c_in))``.

    Args:
        c_eq: ``(m_eq,)`` equality constraints (may be empty).
        c_in: ``(m_in,)`` inequality constraints (may be empty).

    Returns:
        ``()`` violation, ``>= 0``.
    """
    v_eq = jnp.max(jnp.abs(c_eq), initial=0.0)
    v_in = jnp.max(c_in, initial=0.0)
    return jnp.maximum(v_eq, v_in)


def _inf_norm(v: jax.Array) -> jax.Array:
    return jnp.max(jnp.abs(v), initial=0.0)


def _all_finite(*arrays: jax.Array) -> jax.Array:
    ok = jnp.asarray(True)
    for a in arrays:
        ok = ok & jnp.all(jnp.isfinite(a))
    return ok


def _check_settings(s: ALSettings) -> None:
    if s.inner not in _INNER_CHOICES:
        raise ValueError(f"ALSettings.inner must be one of {_INNER_CHOICES}, got {s.inner!r}")
    ints = (
        "max_outer",
        "max_inner",
        "max_linesearch",
        "memory_size",
        "stall_iters",
        "max_stuck_outer",
    )
    if any(getattr(s, k) < 1 for k in ints):
        raise ValueError(f"{', '.join(ints)} must be >= 1")
    if not (s.penalty_init > 0 and s.penalty_growth >= 1 and s.penalty_max >= s.penalty_init):
        raise ValueError("need penalty_init > 0, penalty_growth >= 1, penalty_max >= penalty_init")
    if not (0 < s.armijo_c1 < s.wolfe_c2 < 1):
        raise ValueError("need 0 < armijo_c1 < wolfe_c2 < 1")
    if s.ls_expand <= 1:
        raise ValueError("ls_expand must be > 1")


class _Outer(NamedTuple):
    """Result of one multiplier/penalty update (internal)."""

    lam_eq: jax.Array
    lam_in: jax.Array
    mu: jax.Array
    kkt: jax.Array
    viol: jax.Array
    stat: jax.Array
    converged: jax.Array


def _outer_update(
    s: ALSettings,
    f: jax.Array,
    c_eq: jax.Array,
    c_in: jax.Array,
    g: jax.Array,
    lam_eq: jax.Array,
    lam_in: jax.Array,
    mu: jax.Array,
    prev_kkt: jax.Array,
) -> _Outer:
    """Multiplier/penalty update and convergence test at the end of an inner loop.

    ``g`` is the merit gradient at the point for the *old* multipliers, which is
    the Lagrangian gradient for the (unclipped) new ones.
    """
    dtype = g.dtype
    viol = max_violation(c_eq, c_in)
    comp = _inf_norm(jnp.maximum(c_in, -lam_in / mu))
    kkt = jnp.maximum(_inf_norm(c_eq), comp)
    stat = _inf_norm(g) / jnp.maximum(1.0, jnp.abs(f))
    lmax = s.multiplier_max
    new_eq = jnp.clip(lam_eq + mu * c_eq, -lmax, lmax)
    new_in = jnp.clip(lam_in + mu * c_in, 0.0, lmax)
    converged = (viol <= s.feas_tol) & (kkt <= s.feas_tol) & (stat <= s.stat_tol)
    grow = (kkt > s.feas_tol) & (kkt > s.violation_decrease * prev_kkt)
    new_mu = jnp.where(grow, jnp.minimum(mu * s.penalty_growth, s.penalty_max), mu)
    return _Outer(
        new_eq.astype(dtype),
        new_in.astype(dtype),
        new_mu.astype(dtype),
        kkt.astype(dtype),
        viol.astype(dtype),
        stat.astype(dtype),
        converged,
    )


def _inner_tol(s: ALSettings, n_outer: jax.Array, dtype: Any) -> jax.Array:
    if s.inner_tol_init <= s.stat_tol:
        return jnp.asarray(s.stat_tol, dtype)
    sched = s.inner_tol_init * jnp.power(jnp.asarray(s.inner_tol_decay, dtype), n_outer)
    return jnp.maximum(jnp.asarray(s.stat_tol, dtype), sched).astype(dtype)


def _make_merit(fun: FunType, args: Any, dtype: Any):
    """Merit ``x, lam_eq, lam_in, mu -> (L_A, (f, c_eq, c_in))`` (one ``fun`` call)."""

    def merit(x, lam_eq, lam_in, mu):
        f, c_eq, c_in = fun(x, args)
        f = jnp.asarray(f, dtype).reshape(())
        c_eq = jnp.asarray(c_eq, dtype).reshape(-1)
        c_in = jnp.asarray(c_in, dtype).reshape(-1)
        return augmented_lagrangian(f, c_eq, c_in, lam_eq, lam_in, mu), (f, c_eq, c_in)

    return merit


def al_minimize(
    fun: FunType,
    x0: jax.Array,
    settings: ALSettings = ALSettings(),
    args: Any = None,
) -> ALResult:
    """Minimise ``f(x)`` s.t. ``c_eq(x) = 0``, ``c_in(x) <= 0`` by a PHR augmented Lagrangian.

    Jittable and vmappable (``jax.vmap(lambda x0: al_minimize(fun, x0, s, args))``);
    when jitting this function directly, mark ``fun`` and ``settings`` static.

    Args:
        fun: ``fun(x, args) -> (f, c_eq, c_in)`` with shapes ``()``, ``(m_eq,)``,
            ``(m_in,)`` (either may be ``(0,)``).  Called once per merit
            evaluation; differentiated with ``jax.value_and_grad``.
        x0: ``(n,)`` starting point; its (floating) dtype is the working precision.
        settings: Static :class:`ALSettings`.
        args: Pytree passed through to ``fun`` (may contain traced arrays).

    Returns:
        :class:`ALResult` with per-start scalars and the final multipliers.
    """
    _check_settings(settings)
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(jnp.result_type(float))
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (n,), got {x0.shape}")
    dtype = x0.dtype
    out_shape = jax.eval_shape(lambda x: fun(x, args), x0)
    m_eq = math.prod(out_shape[1].shape)
    m_in = math.prod(out_shape[2].shape)
    merit = _make_merit(fun, args, dtype)
    if settings.inner == "lbfgs_wolfe":
        return _to_result(_solve_flat(merit, x0, settings, m_eq, m_in))
    return _solve_nested(merit, x0, settings, m_eq, m_in)


def _setup(fun, x0, settings, args):
    _check_settings(settings)
    if settings.inner != "lbfgs_wolfe":
        raise ValueError("resumable solves (al_init / al_resume) need inner='lbfgs_wolfe'")
    out_shape = jax.eval_shape(lambda x: fun(x, args), x0)
    m_eq = math.prod(out_shape[1].shape)
    m_in = math.prod(out_shape[2].shape)
    return _make_merit(fun, args, x0.dtype), m_eq, m_in


def al_init(fun: FunType, x0: jax.Array, settings: ALSettings = ALSettings(), args: Any = None):
    """The state of :func:`al_minimize` before its first evaluation (one start; vmappable).

    With :func:`al_resume` and :func:`al_result` the same solve runs in chunks, so that a caller
    can report progress between them; the result is the same as al_minimize's.
    """
    x0 = jnp.asarray(x0)
    merit, m_eq, m_in = _setup(fun, x0, settings, args)
    return _solve_flat(merit, x0, settings, m_eq, m_in, run=False)


def al_resume(
    fun: FunType, state, until_evals, settings: ALSettings = ALSettings(), args: Any = None
):
    """Run the solve from `state` until it is done or has used `until_evals` evaluations."""
    merit, m_eq, m_in = _setup(fun, state.x, settings, args)
    return _solve_flat(merit, state.x, settings, m_eq, m_in, state=state, until=until_evals)


def al_result(state) -> ALResult:
    """The :class:`ALResult` of a (finished or interrupted) resumable solve."""
    return _to_result(state)


# --------------------------------------------------------------------------------------
# Default: flat single-loop solver (L-BFGS from optax + weak-Wolfe line search)
# --------------------------------------------------------------------------------------

_MODE_EVAL = 0  # next evaluation at x itself (start, or after a multiplier update)
_MODE_LS = 1  # next evaluation is a line-search trial x + t d


class _Flat(NamedTuple):
    # accepted iterate and its evaluation for the current multipliers
    x: jax.Array
    phi: jax.Array
    g: jax.Array
    f: jax.Array
    c_eq: jax.Array
    c_in: jax.Array
    # augmented Lagrangian
    lam_eq: jax.Array
    lam_in: jax.Array
    mu: jax.Array
    prev_kkt: jax.Array
    mu_changed: jax.Array  # the last outer update changed mu
    # L-BFGS
    lbfgs: Any
    gamma: jax.Array  # last s.y / y.y (or -1 if none yet)
    d: jax.Array
    fresh: jax.Array  # d is a (scaled) steepest-descent direction after a reset
    # line search
    slope0: jax.Array
    t: jax.Array
    lo: jax.Array
    phi_lo: jax.Array
    slope_lo: jax.Array
    hi: jax.Array
    n_ls: jax.Array
    forced: jax.Array
    seen_finite: jax.Array
    mode: jax.Array
    # stall detection (per inner loop)
    phi_best: jax.Array
    gn_best: jax.Array
    n_noprog: jax.Array
    n_stuck: jax.Array  # consecutive outer iterations without an accepted step
    # bookkeeping
    k_inner: jax.Array
    n_inner: jax.Array
    n_outer: jax.Array
    n_evals: jax.Array
    viol: jax.Array
    kkt: jax.Array
    stat: jax.Array
    converged: jax.Array
    failed: jax.Array
    done: jax.Array


def _where(pred: jax.Array, a: Any, b: Any) -> Any:
    return jax.tree.map(lambda u, v: jnp.where(pred, u, v), a, b)


def _solve_flat(
    merit,
    x0: jax.Array,
    s: ALSettings,
    m_eq: int,
    m_in: int,
    *,
    state=None,
    until=None,
    run: bool = True,
) -> _Flat:
    """The flat solver's state after running (or, with run=False, before running).

    `state` resumes an earlier state; `until` stops the loop once a start has used that many
    evaluations (the caller reports progress between such chunks).
    """
    dtype = x0.dtype
    itype = jnp.int32
    vg = jax.value_and_grad(merit, has_aux=True)
    lbfgs = optax.scale_by_lbfgs(memory_size=s.memory_size, scale_init_precond=True)
    m = s.memory_size

    def sc(v) -> jax.Array:
        return jnp.asarray(v, dtype)

    def ic(v) -> jax.Array:
        return jnp.asarray(v, itype)

    inf = sc(jnp.inf)
    eps = float(jnp.finfo(dtype).eps)
    stall_tol = s.stall_tol if s.stall_tol > 0 else 10.0 * eps
    ls_ftol = s.ls_ftol if s.ls_ftol > 0 else 100.0 * eps
    st0 = lbfgs.init(x0)
    max_evals = (
        s.max_fun_evals
        if s.max_fun_evals > 0
        else (s.max_outer * (s.max_inner * (s.max_linesearch + 1) + 2))
    )

    def reset_direction(x, g, gamma):
        """Empty L-BFGS memory at (x, g) and a scaled steepest-descent direction.

        The state is what ``optax.scale_by_lbfgs`` produces from ``init`` after one
        update at (x, g) (``count=1``); the direction is ``-gamma g`` with the last
        accepted ``gamma = s.y/y.y`` when known, else optax's first-step scaling
        ``-min(1, 1/|g|_2) g``.
        """
        st = lbfgs.init(x)._replace(count=jnp.ones_like(st0.count), params=x, updates=g)
        first = jnp.minimum(1.0, 1.0 / jnp.linalg.norm(g))
        d = -jnp.where(gamma > 0, gamma, first) * g
        return d.astype(dtype), st

    def body(c: _Flat) -> _Flat:
        eval_at_x = c.mode == _MODE_EVAL
        t_eval = jnp.where(eval_at_x | c.done, sc(0.0), c.t)
        xe = c.x + t_eval * c.d
        (phi_e, (f_e, ceq_e, cin_e)), g_e = vg(xe, c.lam_eq, c.lam_in, c.mu)
        finite = _all_finite(phi_e, g_e, f_e, ceq_e, cin_e)
        # keep non-finite values out of the (always computed) arithmetic below
        phi_e = jnp.where(finite, phi_e, inf)
        g_e = jnp.where(finite, g_e, 0.0)
        slope_e = jnp.where(finite, jnp.dot(g_e, c.d), sc(0.0))

        # ---------------- line-search trial bookkeeping ----------------
        ls = ~eval_at_x
        # sufficient decrease: Armijo, or approximately (merit unchanged up to
        # rounding and the slope along d no longer strongly positive)
        scale_phi = jnp.maximum(1.0, jnp.abs(c.phi))
        approx = (phi_e <= c.phi + ls_ftol * scale_phi) & (slope_e <= -0.8 * c.slope0)
        armijo = finite & ((phi_e <= c.phi + s.armijo_c1 * c.t * c.slope0) | approx)
        curv = slope_e >= s.wolfe_c2 * c.slope0
        accept_ls = ls & armijo & (curv | c.forced)
        up = armijo & ~curv  # step too short: new lower bracket
        lo = jnp.where(up, c.t, c.lo)
        phi_lo = jnp.where(up, phi_e, c.phi_lo)
        slope_lo = jnp.where(up, slope_e, c.slope_lo)
        hi = jnp.where(~armijo, c.t, c.hi)
        w = hi - lo
        # quadratic through (lo, phi_lo, slope_lo) and (hi, phi_e), safeguarded
        denom = 2.0 * (phi_e - phi_lo - slope_lo * w)
        tq = lo - slope_lo * w * w / jnp.where(denom > 0, denom, sc(1.0))
        tq = jnp.where((denom > 0) & jnp.isfinite(tq), tq, lo + 0.5 * w)
        t_shrink = jnp.clip(tq, lo + 0.1 * w, lo + 0.5 * w)
        t_shrink = jnp.where(finite, t_shrink, lo + 0.2 * w)
        t_up = jnp.where(jnp.isfinite(c.hi), 0.5 * (lo + c.hi), c.t * s.ls_expand)
        t_next = jnp.where(up, t_up, t_shrink)
        n_ls = c.n_ls + 1
        # a next trial step below the resolution of x ends the search as well
        tiny = t_next * _inf_norm(c.d) <= 4.0 * eps * jnp.maximum(1.0, _inf_norm(c.x))
        exhausted = ls & ~accept_ls & ((n_ls >= s.max_linesearch) | c.forced | tiny)
        fallback = exhausted & ~c.forced & (lo > 0)  # retry best Armijo point, accept it
        ls_fail = exhausted & ~fallback
        seen_finite = c.seen_finite | finite
        stagnate = ls_fail & c.fresh  # no descent even along steepest descent
        ls_dead = stagnate & ~seen_finite  # ... and every trial was NaN/inf
        restart = ls_fail & ~c.fresh  # drop the L-BFGS memory, retry from x

        # ---------------- new accepted point ----------------
        eval_ok = eval_at_x & finite
        eval_bad = eval_at_x & ~finite & ~c.done
        got_pt = (accept_ls | eval_ok) & ~c.done
        diverged = got_pt & (_inf_norm(xe) > s.x_max)  # failed; keeps the previous x
        new_pt = got_pt & ~diverged
        # L-BFGS direction at the new point: one optax update per loop trip.  After
        # an accepted trial it adds the pair (xe - x, g_e - g).  After a
        # re-evaluation at the same x (new multipliers) with keep_memory, the last
        # pair (s, y) is re-inserted into its own slot (count rewound by one, the
        # previous point set to (x - s, g_e - y)): the memory and the identity
        # scaling s.y/y.y are unchanged and (x, g_e) becomes the previous point.
        st = c.lbfgs
        idx = (st.count - 2) % m
        s_last = st.diff_params_memory[idx]
        y_last = st.diff_updates_memory[idx]
        st_keep = st._replace(count=st.count - 1, params=xe - s_last, updates=g_e - y_last)
        can_keep = (st.count >= 2) & ~c.mu_changed if s.keep_memory else jnp.asarray(False)
        st_in = _where(eval_at_x, st_keep, st)
        pg, st_upd = lbfgs.update(g_e, st_in, xe)
        s_vec = xe - c.x
        y_vec = g_e - c.g
        sy = jnp.dot(s_vec, y_vec)
        yy = jnp.dot(y_vec, y_vec)
        gamma_acc = jnp.where(
            accept_ls & (sy > 0) & (yy > 0), sy / jnp.where(yy > 0, yy, 1.0), c.gamma
        )
        # the point that the rest of this step works with
        x_p = jnp.where(new_pt, xe, c.x)
        phi_p = jnp.where(new_pt, phi_e, c.phi)
        g_p = jnp.where(new_pt, g_e, c.g)
        f_p = jnp.where(new_pt, f_e, c.f)
        ceq_p = jnp.where(new_pt, ceq_e, c.c_eq)
        cin_p = jnp.where(new_pt, cin_e, c.c_in)
        gamma_p = jnp.where(new_pt, gamma_acc, c.gamma)
        k_inner = c.k_inner + jnp.where(accept_ls & ~c.done, 1, 0).astype(itype)
        d_p = jnp.where(new_pt, -pg.astype(dtype), c.d)
        st_p = _where(new_pt, st_upd, c.lbfgs)
        # reset the memory: re-evaluation without keep, line-search restart, or a
        # non-descent L-BFGS direction
        bad_dir = new_pt & ~(jnp.dot(g_p, d_p) < 0)
        need_reset = (new_pt & eval_at_x & ~can_keep) | restart | bad_dir
        d_sd, st_sd = reset_direction(x_p, g_p, gamma_p)
        d_p = jnp.where(need_reset, d_sd, d_p)
        st_p = _where(need_reset, st_sd, st_p)
        fresh_p = need_reset | (c.fresh & ~new_pt)
        slope0 = jnp.dot(g_p, d_p)

        # ---------------- inner termination & outer update ----------------
        tol = _inner_tol(s, c.n_outer, dtype) * jnp.maximum(1.0, jnp.abs(f_p))
        small_g = _inf_norm(g_p) <= tol
        # stall: stall_iters consecutive accepted steps that neither lower the best
        # merit value (beyond rounding) nor halve the best gradient norm
        gn_p = _inf_norm(g_p)
        better_phi = phi_e < c.phi_best - stall_tol * jnp.maximum(1.0, jnp.abs(c.phi_best))
        better_g = gn_p < 0.5 * c.gn_best
        n_noprog = jnp.where(better_phi | better_g, ic(0), c.n_noprog + 1)
        n_noprog = jnp.where(accept_ls, n_noprog, c.n_noprog)
        n_noprog = jnp.where(eval_at_x, ic(0), n_noprog)
        phi_best = jnp.where(eval_at_x | (accept_ls & better_phi), phi_p, c.phi_best)
        gn_best = jnp.where(eval_at_x | (accept_ls & better_g), gn_p, c.gn_best)
        stall = accept_ls & (n_noprog >= s.stall_iters)
        inner_done = (new_pt & (small_g | (k_inner >= s.max_inner) | ~(slope0 < 0) | stall)) | (
            stagnate & ~ls_dead
        )
        o = _outer_update(s, f_p, ceq_p, cin_p, g_p, c.lam_eq, c.lam_in, c.mu, c.prev_kkt)
        n_outer = c.n_outer + jnp.where(inner_done, 1, 0).astype(itype)
        n_evals = c.n_evals + jnp.where(c.done, 0, 1).astype(itype)
        failed = c.failed | eval_bad | ls_dead | diverged
        converged = c.converged | (inner_done & o.converged)
        # an inner loop that could not move x although its gradient is not small
        # (line search failed from the start); a small gradient is not "stuck": the
        # multipliers may legitimately need several updates before x has to move
        stuck = (k_inner == 0) & ~small_g
        n_stuck = jnp.where(inner_done, jnp.where(stuck, c.n_stuck + 1, ic(0)), c.n_stuck)
        done = (
            c.done
            | failed
            | converged
            | (n_outer >= s.max_outer)
            | (n_evals >= max_evals)
            | (n_stuck >= s.max_stuck_outer)
        )

        # ---------------- assemble the next carry ----------------
        new_ls = (new_pt | restart) & ~inner_done  # start a fresh line search
        cont_ls = ls & ~accept_ls & ~exhausted  # continue the current one
        nxt = c._replace(
            x=x_p,
            phi=phi_p,
            g=g_p,
            f=f_p,
            c_eq=ceq_p,
            c_in=cin_p,
            lam_eq=jnp.where(inner_done, o.lam_eq, c.lam_eq),
            lam_in=jnp.where(inner_done, o.lam_in, c.lam_in),
            mu=jnp.where(inner_done & ~converged, o.mu, c.mu),
            prev_kkt=jnp.where(inner_done, o.kkt, c.prev_kkt),
            mu_changed=jnp.where(inner_done, (o.mu != c.mu) & ~converged, c.mu_changed),
            lbfgs=st_p,
            gamma=gamma_p,
            d=d_p,
            fresh=fresh_p,
            slope0=jnp.where(new_ls, slope0, c.slope0),
            t=jnp.where(new_ls, sc(1.0), jnp.where(fallback, lo, jnp.where(cont_ls, t_next, c.t))),
            lo=jnp.where(new_ls, sc(0.0), lo),
            phi_lo=jnp.where(new_ls, phi_p, phi_lo),
            slope_lo=jnp.where(new_ls, slope0, slope_lo),
            hi=jnp.where(new_ls, inf, hi),
            n_ls=jnp.where(new_ls, ic(0), n_ls),
            forced=jnp.where(new_ls, False, fallback),
            seen_finite=jnp.where(new_ls, False, seen_finite),
            phi_best=phi_best,
            gn_best=gn_best,
            n_noprog=n_noprog,
            n_stuck=n_stuck,
            mode=jnp.where(inner_done, ic(_MODE_EVAL), jnp.where(new_ls, ic(_MODE_LS), c.mode)),
            k_inner=jnp.where(inner_done, ic(0), k_inner),
            n_inner=c.n_inner + jnp.where(accept_ls & ~c.done, 1, 0).astype(itype),
            n_outer=n_outer,
            n_evals=n_evals,
            viol=jnp.where(new_pt | inner_done, o.viol, c.viol),
            kkt=jnp.where(inner_done, o.kkt, c.kkt),
            stat=jnp.where(inner_done, o.stat, c.stat),
            converged=converged,
            failed=failed,
            done=done,
        )
        # Starts that are already done are frozen by while_loop itself: solo, the loop
        # stops; under vmap, JAX's batching rule selects the old carry for them.
        return nxt

    def cond(c: _Flat) -> jax.Array:
        if until is None:
            return ~c.done
        return ~c.done & (c.n_evals < until)

    zeros_n = jnp.zeros_like(x0)
    init = _Flat(
        x=x0,
        phi=inf,
        g=zeros_n,
        f=sc(jnp.nan),
        c_eq=jnp.zeros((m_eq,), dtype),
        c_in=jnp.zeros((m_in,), dtype),
        lam_eq=jnp.zeros((m_eq,), dtype),
        lam_in=jnp.zeros((m_in,), dtype),
        mu=sc(s.penalty_init),
        prev_kkt=inf,
        mu_changed=jnp.asarray(False),
        lbfgs=st0,
        gamma=sc(-1.0),
        d=zeros_n,
        fresh=jnp.asarray(True),
        slope0=sc(0.0),
        t=sc(1.0),
        lo=sc(0.0),
        phi_lo=inf,
        slope_lo=sc(0.0),
        hi=inf,
        n_ls=ic(0),
        forced=jnp.asarray(False),
        seen_finite=jnp.asarray(False),
        mode=ic(_MODE_EVAL),
        phi_best=inf,
        gn_best=inf,
        n_noprog=ic(0),
        n_stuck=ic(0),
        k_inner=ic(0),
        n_inner=ic(0),
        n_outer=ic(0),
        n_evals=ic(0),
        viol=inf,
        kkt=inf,
        stat=inf,
        converged=jnp.asarray(False),
        failed=jnp.asarray(False),
        done=jnp.asarray(False),
    )
    if state is not None:
        init = state
    if not run:
        return init
    return jax.lax.while_loop(cond, body, init)


def _to_result(c: _Flat | _Nested) -> ALResult:
    """The public result of either solver's loop state (both carry these fields)."""
    return ALResult(
        x=c.x,
        f=c.f,
        max_violation=c.viol,
        kkt_violation=c.kkt,
        lam_eq=c.lam_eq,
        lam_in=c.lam_in,
        penalty=c.mu,
        converged=c.converged,
        failed=c.failed,
        n_outer=c.n_outer,
        n_inner=c.n_inner,
        n_fun_evals=c.n_evals,
        stationarity=c.stat,
    )


# --------------------------------------------------------------------------------------
# Alternatives kept for comparison: optax.lbfgs (zoom or backtracking) in nested loops
# --------------------------------------------------------------------------------------


class _Nested(NamedTuple):
    x: jax.Array
    f: jax.Array
    lam_eq: jax.Array
    lam_in: jax.Array
    mu: jax.Array
    prev_kkt: jax.Array
    n_inner: jax.Array
    n_outer: jax.Array
    n_evals: jax.Array
    viol: jax.Array
    kkt: jax.Array
    stat: jax.Array
    converged: jax.Array
    failed: jax.Array
    done: jax.Array


def _solve_nested(merit, x0: jax.Array, s: ALSettings, m_eq: int, m_in: int) -> ALResult:
    dtype = x0.dtype
    itype = jnp.int32
    vg = jax.value_and_grad(merit, has_aux=True)
    if s.inner == "optax_zoom":
        opt = optax.lbfgs(memory_size=s.memory_size)
    else:
        opt = optax.lbfgs(
            memory_size=s.memory_size,
            linesearch=optax.scale_by_backtracking_linesearch(
                max_backtracking_steps=s.max_linesearch,
                slope_rtol=s.armijo_c1,
                store_grad=True,
            ),
        )
    max_evals = s.max_fun_evals if s.max_fun_evals > 0 else 2**30

    def outer_body(c: _Nested) -> _Nested:
        lam_eq, lam_in, mu = c.lam_eq, c.lam_in, c.mu

        def value_fn(x):
            return merit(x, lam_eq, lam_in, mu)[0]

        (phi0, (f0, _, _)), g0 = vg(c.x, lam_eq, lam_in, mu)
        ok0 = _all_finite(phi0, g0)
        st = opt.init(c.x)
        st = optax.tree.set(st, value=phi0, grad=g0)
        tol = _inner_tol(s, c.n_outer, dtype)

        def inner_cond(ic_):
            x, st, k, nev, bad = ic_
            g = optax.tree.get(st, "grad")
            v = optax.tree.get(st, "value")
            small = _inf_norm(g) <= tol * jnp.maximum(1.0, jnp.abs(v))
            return ~small & (k < s.max_inner) & ~bad & (c.n_evals + nev < max_evals)

        def inner_body(ic_):
            x, st, k, nev, bad = ic_
            v = optax.tree.get(st, "value")
            g = optax.tree.get(st, "grad")
            upd, st_new = opt.update(g, st, x, value=v, grad=g, value_fn=value_fn)
            x_new = optax.apply_updates(x, upd)
            info = optax.tree.get(st_new, "info")
            nls = info.num_linesearch_steps.astype(itype)
            v_new = optax.tree.get(st_new, "value")
            g_new = optax.tree.get(st_new, "grad")
            bad_new = ~_all_finite(x_new, v_new, g_new) | (_inf_norm(x_new) > s.x_max)
            x_new = jnp.where(bad_new, x, x_new)
            st_new = _where(bad_new, st, st_new)
            stuck = jnp.all(x_new == x)
            return x_new, st_new, k + 1, nev + nls, bad_new | stuck

        x, _, k, nev, bad = jax.lax.while_loop(
            inner_cond, inner_body, (c.x, st, jnp.asarray(0, itype), jnp.asarray(1, itype), ~ok0)
        )
        (phi1, (f1, ceq1, cin1)), g1 = vg(x, lam_eq, lam_in, mu)
        nev = nev + 1
        ok1 = _all_finite(phi1, g1, f1, ceq1, cin1)
        o = _outer_update(s, f1, ceq1, cin1, g1, lam_eq, lam_in, mu, c.prev_kkt)
        failed = ~ok0 | ~ok1 | (_inf_norm(x) > s.x_max)
        n_outer = c.n_outer + 1
        n_evals = c.n_evals + nev
        converged = o.converged & ~failed
        done = failed | converged | (n_outer >= s.max_outer) | (n_evals >= max_evals)
        nxt = _Nested(
            x=jnp.where(failed, c.x, x),
            f=jnp.where(failed, c.f, f1),
            lam_eq=jnp.where(failed, lam_eq, o.lam_eq),
            lam_in=jnp.where(failed, lam_in, o.lam_in),
            mu=jnp.where(failed | converged, mu, o.mu),
            prev_kkt=o.kkt,
            n_inner=c.n_inner + k,
            n_outer=n_outer,
            n_evals=n_evals,
            viol=jnp.where(failed, c.viol, o.viol),
            kkt=jnp.where(failed, c.kkt, o.kkt),
            stat=jnp.where(failed, c.stat, o.stat),
            converged=converged,
            failed=failed,
            done=done,
        )
        return _where(c.done, c, nxt)

    sc = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    init = _Nested(
        x=x0,
        f=sc(jnp.nan),
        lam_eq=jnp.zeros((m_eq,), dtype),
        lam_in=jnp.zeros((m_in,), dtype),
        mu=sc(s.penalty_init),
        prev_kkt=sc(jnp.inf),
        n_inner=jnp.asarray(0, itype),
        n_outer=jnp.asarray(0, itype),
        n_evals=jnp.asarray(0, itype),
        viol=sc(jnp.inf),
        kkt=sc(jnp.inf),
        stat=sc(jnp.inf),
        converged=jnp.asarray(False),
        failed=jnp.asarray(False),
        done=jnp.asarray(False),
    )
    c = jax.lax.while_loop(lambda c: ~c.done, outer_body, init)
    return _to_result(c)
