"""Uniform cubic B-spline joint trajectories (eq. 17, 18) and their boundary conditions (IV-B).

A trajectory of one joint is Np control points B_0..B_{Np-1} over t in [0, t_f]; segment
j = floor(t / t_f * (Np - 3)), local u = t / t_f * (Np - 3) - j, and t = t_f belongs to the last
segment. Evaluation at fixed times is linear in the control points, so it is a precomputed basis
matrix (numpy, built once) times the control points: cheap, exact, and trivially differentiable.

(The matrix printed in eq. 17 has its rows in reverse order and one sign typo; we use the standard
uniform cubic B-spline basis it denotes.)
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def unit_segment(n_ctrl: int, s):
    """Segment index j and local u of the normalised times s = t / t_f in [0, 1]."""
    if n_ctrl < 4:
        raise ValueError(f"a cubic B-spline needs at least 4 control points, got {n_ctrl}")
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0) * (n_ctrl - 3)
    j = np.minimum(np.floor(s), n_ctrl - 4).astype(int)
    return j, s - j


def time_scale(n_ctrl: int, step_time):
    """(1, h, h^2), h = (Np - 3) / t_f: what `unit_basis`' rows are multiplied by to give the
    basis of a step of duration t_f (numpy for a number, jax for a traced t_f)."""
    h = (n_ctrl - 3) / step_time
    xp = np if isinstance(h, (float, np.floating, np.ndarray)) else jnp
    return xp.stack([xp.ones_like(h), h, h * h])


def unit_basis(n_ctrl: int, s) -> np.ndarray:
    """Basis matrices (3, Np, K) at normalised times s = t / t_f (K,), with the derivatives
    taken per segment length (the basis of a step of t_f = Np - 3 s): times `time_scale` row by
    row, the basis of any t_f. The via points and the cost samples of every case are uniform in
    s, so this part is the same for every gait; only the time scale differs."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    j, u = unit_segment(n_ctrl, s)
    w0 = (
        np.stack([(1 - u) ** 3, 3 * u**3 - 6 * u**2 + 4, -3 * u**3 + 3 * u**2 + 3 * u + 1, u**3])
        / 6
    )
    w1 = np.stack([-((1 - u) ** 2), 3 * u**2 - 4 * u, -3 * u**2 + 2 * u + 1, u**2]) / 2
    w2 = np.stack([1 - u, 3 * u - 2, 1 - 3 * u, u])
    out = np.zeros((3, n_ctrl, len(s)))
    cols = np.arange(len(s))
    for i in range(4):
        for d, w in enumerate((w0, w1, w2)):
            np.add.at(out[d], (j + i, cols), w[i])
    return out


def basis(n_ctrl: int, t, step_time: float) -> np.ndarray:
    """Basis matrices (3, Np, K): q(t_k) = sum_n B_n * basis[0, n, k]; [1], [2] for d/dt, d2/dt2."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return unit_basis(n_ctrl, t / step_time) * time_scale(n_ctrl, float(step_time))[:, None, None]


def evaluate(ctrl, basis_matrices):
    """Joint states from control points.

    Args:
      ctrl: (..., J, Np) control points (rad).
      basis_matrices: (3, Np, K) from `basis`.

    Returns:
      q, qd, qdd: each (..., K, J): rad, rad/s, rad/s^2.
    """
    b = jnp.asarray(basis_matrices, dtype=jnp.asarray(ctrl).dtype)
    return tuple(jnp.einsum("...jn,nk->...kj", ctrl, b[d]) for d in range(3))


def evaluate_at(ctrl, t, step_time: float):
    """`evaluate` at concrete times t (K,) s."""
    return evaluate(ctrl, basis(jnp.shape(ctrl)[-1], t, step_time))


_UNIT_BOUNDARY = np.array([[1 / 6, 4 / 6, 1 / 6], [-1 / 2, 0.0, 1 / 2], [1.0, -2.0, 1.0]])


def boundary_matrix(n_ctrl: int, step_time) -> np.ndarray:
    """(3, 3) M with (q, qd, qdd) = M @ (three control points) at either boundary.

    At t = 0 the three are B_0..B_2, at t = t_f the last three; the map is the same. Row d is
    the unit map's row times h^d (`time_scale`), so t_f may be traced.
    """
    return _UNIT_BOUNDARY * time_scale(n_ctrl, step_time)[:, None]


def boundary_ctrl(q, qd, qdd, n_ctrl: int, step_time):
    """Three control points (..., 3) that give the boundary state (q, qd, qdd) (each (...,))."""
    state = jnp.stack(jnp.broadcast_arrays(q, qd, qdd), axis=-1)
    scale = jnp.asarray(time_scale(n_ctrl, step_time), state.dtype)
    # M^-1 = M_unit^-1 diag(1, 1/h, 1/h^2): its first column, (1, 1, 1), does not depend on t_f
    minv = jnp.asarray(np.linalg.inv(_UNIT_BOUNDARY), state.dtype)
    return jnp.einsum("ij,...j->...i", minv, state / scale.reshape((1,) * (state.ndim - 1) + (3,)))


def boundary_state(ctrl3, n_ctrl: int, step_time):
    """(q, qd, qdd) (each (...,)) from three boundary control points (..., 3)."""
    m = jnp.asarray(boundary_matrix(n_ctrl, step_time), dtype=jnp.asarray(ctrl3).dtype)
    s = jnp.einsum("ij,...j->...i", m, ctrl3)
    return s[..., 0], s[..., 1], s[..., 2]


def n_free(n_ctrl: int, periodic: bool = True) -> int:
    """Free parameters per joint: Np - 3 (periodic, eq. 19) or Np - 6 (fixed start and end)."""
    k = n_ctrl - (3 if periodic else 6)
    if n_ctrl < 6 or k < 0:
        raise ValueError(f"n_ctrl must be >= 6, got {n_ctrl}")
    return k


def periodic_ctrl(free, mirror_index, mirror_sign):
    """Full control points of a periodic step (eq. 19).

    The start state of every joint is the mirrored end state of its partner: since the state at
    a boundary depends only on its three nearest control points, B_0..B_2 of joint i are
    m(i) * B_{Np-3}..B_{Np-1} of its mirror partner.

    Args:
      free: (..., 12, Np - 3) the last Np - 3 control points of every joint.
      mirror_index: (12,) int, mirror partner of each joint. mirror_sign: (12,) +-1.

    Returns:
      (..., 12, Np) control points.
    """
    free = jnp.asarray(free)
    sign = np.asarray(mirror_sign, dtype=float).reshape((1,) * (free.ndim - 2) + (-1, 1))
    head = free[..., np.asarray(mirror_index), -3:] * jnp.asarray(sign, free.dtype)
    return jnp.concatenate([head, free], axis=-1)


def periodic_free(ctrl):
    """Inverse of `periodic_ctrl`: the free parameters (..., 12, Np - 3) of full control points."""
    return jnp.asarray(ctrl)[..., 3:]


def fixed_ctrl(free, start, end, n_ctrl: int, step_time: float):
    """Control points of a step between given states (the paper's other case, IV-B).

    Args:
      free: (..., J, Np - 6) interior control points.
      start, end: (q, qd, qdd) tuples of (..., J) arrays at t = 0 and t = t_f.
    """
    head = boundary_ctrl(*start, n_ctrl, step_time)
    tail = boundary_ctrl(*end, n_ctrl, step_time)
    return jnp.concatenate([head, jnp.asarray(free, head.dtype), tail], axis=-1)
