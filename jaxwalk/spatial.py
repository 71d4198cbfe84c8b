"""3-D vector algebra in structure-of-arrays form, with constant folding.

A vector is a tuple of 3 scalars, a rotation a tuple of 3 rows of 3 scalars. A scalar is either a
Python float (a model constant) or a JAX array of any batch shape. Every operation is elementwise
over the batch, so the whole kinematic tree compiles to a few fused loops with no gathers,
scatters or tiny matrix products, and its reverse-mode derivative is just as cheap. Products with
constant 0 or +-1 are folded away in Python, so axis-aligned joints and identity frames cost
nothing at run time.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def is_const(a) -> bool:
    return isinstance(a, (float, int))


def mul(a, b):
    if is_const(a):
        if a == 0:
            return 0.0
        if a == 1:
            return b
        if a == -1:
            return neg(b)
        if is_const(b):
            return float(a) * float(b)
    if is_const(b):
        return mul(b, a)
    return a * b


def neg(a):
    return -float(a) if is_const(a) else -a


def add(*terms):
    """Sum of scalars, constants folded."""
    const = 0.0
    out = None
    for t in terms:
        if is_const(t):
            const += float(t)
        else:
            out = t if out is None else out + t
    if out is None:
        return const
    return out if const == 0 else out + const


def sub(a, b):
    return add(a, neg(b))


# ---------------------------------------------------------------- vectors
def vconst(v) -> tuple:
    return tuple(float(x) for x in np.asarray(v, dtype=float))


def vadd(*vs):
    return tuple(add(*(v[i] for v in vs)) for i in range(3))


def vsub(a, b):
    return tuple(sub(a[i], b[i]) for i in range(3))


def vscale(s, v):
    return tuple(mul(s, x) for x in v)


def dot(a, b):
    return add(*(mul(a[i], b[i]) for i in range(3)))


def cross(a, b):
    return (
        sub(mul(a[1], b[2]), mul(a[2], b[1])),
        sub(mul(a[2], b[0]), mul(a[0], b[2])),
        sub(mul(a[0], b[1]), mul(a[1], b[0])),
    )


def stack(v, axis=-1):
    """Vector of scalars -> array with the 3 components on `axis` (constants broadcast)."""
    arrays = [x for x in v if not is_const(x)]
    if not arrays:
        return jnp.asarray(np.array(v, dtype=float))
    shape = jnp.broadcast_shapes(*(x.shape for x in arrays))
    dtype = arrays[0].dtype
    return jnp.stack([jnp.broadcast_to(jnp.asarray(x, dtype), shape) for x in v], axis=axis)


# ---------------------------------------------------------------- rotations
IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def mconst(m) -> tuple:
    m = np.asarray(m, dtype=float).reshape(3, 3)
    return tuple(tuple(float(x) for x in row) for row in m)


def matvec(m, v):
    return tuple(add(*(mul(m[i][j], v[j]) for j in range(3))) for i in range(3))


def matTvec(m, v):
    return tuple(add(*(mul(m[j][i], v[j]) for j in range(3))) for i in range(3))


def matmul(a, b):
    return tuple(
        tuple(add(*(mul(a[i][k], b[k][j]) for k in range(3))) for j in range(3)) for i in range(3)
    )


def transpose(m):
    return tuple(tuple(m[j][i] for j in range(3)) for i in range(3))


def axis_rotation(axis, c, s):
    """Rotation about a constant unit `axis` by an angle with cosine c and sine s."""
    ax = np.asarray(axis, dtype=float)
    nz = np.flatnonzero(np.abs(ax) > 0)
    if len(nz) == 1 and abs(abs(ax[nz[0]]) - 1) < 1e-12:
        k = int(nz[0])
        sk = mul(float(np.sign(ax[k])), s)
        i, j = (k + 1) % 3, (k + 2) % 3
        rows = [[0.0] * 3 for _ in range(3)]
        rows[k][k] = 1.0
        rows[i][i] = c
        rows[j][j] = c
        rows[i][j] = neg(sk)
        rows[j][i] = sk
        return tuple(tuple(r) for r in rows)
    x, y, z = (float(a) for a in ax)
    t = sub(1.0, c)
    return (
        (add(c, mul(x * x, t)), sub(mul(x * y, t), mul(z, s)), add(mul(x * z, t), mul(y, s))),
        (add(mul(x * y, t), mul(z, s)), add(c, mul(y * y, t)), sub(mul(y * z, t), mul(x, s))),
        (sub(mul(x * z, t), mul(y, s)), add(mul(y * z, t), mul(x, s)), add(c, mul(z * z, t))),
    )


def quat_to_mat(q) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) -> rotation matrix (numpy, for constants)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(m):
    """Rotation (tuple form, arrays) -> quaternion array (..., 4), w >= 0.

    Shepperd's method: of the four algebraically equivalent formulas, the one with the largest
    pivot is selected per element, so the result and its gradient stay well conditioned.
    """
    m = [[jnp.asarray(m[i][j]) for j in range(3)] for i in range(3)]
    tr = m[0][0] + m[1][1] + m[2][2]
    cand = []
    pivots = [tr, m[0][0], m[1][1], m[2][2]]
    # w-pivot
    r = jnp.sqrt(jnp.maximum(1 + tr, 1e-12))
    cand.append(
        (
            0.5 * r,
            (m[2][1] - m[1][2]) / (2 * r),
            (m[0][2] - m[2][0]) / (2 * r),
            (m[1][0] - m[0][1]) / (2 * r),
        )
    )
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        r = jnp.sqrt(jnp.maximum(1 + m[k][k] - m[i][i] - m[j][j], 1e-12))
        w = (m[j][i] - m[i][j]) / (2 * r)
        v = [None] * 3
        v[k] = 0.5 * r
        v[i] = (m[i][k] + m[k][i]) / (2 * r)
        v[j] = (m[j][k] + m[k][j]) / (2 * r)
        cand.append((w, v[0], v[1], v[2]))
    best = jnp.argmax(jnp.stack(pivots), axis=0)
    q = [sum(jnp.where(best == c, cand[c][n], 0.0) for c in range(4)) for n in range(4)]
    sign = jnp.where(q[0] < 0, -1.0, 1.0)
    return jnp.stack([sign * x for x in q], axis=-1)


__all__ = [
    "IDENTITY",
    "add",
    "axis_rotation",
    "cross",
    "dot",
    "is_const",
    "mat_to_quat",
    "matTvec",
    "matmul",
    "matvec",
    "mconst",
    "mul",
    "neg",
    "quat_to_mat",
    "stack",
    "sub",
    "transpose",
    "vadd",
    "vconst",
    "vscale",
    "vsub",
]
