"""Rotation conversions: exponential map, quaternion, rotation matrix, Euler angles.

One quaternion order everywhere: ``(w, x, y, z)``, scalar first. Every function works on
arrays with any leading batch shape and is jit-able and differentiable. Near the angle 0 the
exponential map uses series expansions (and the "double where" trick, so that gradients stay
finite); near the angle pi quaternions and matrices are converted by Shepperd's method, which
picks the best-conditioned of four formulas.

Euler angles follow the BVH convention: for an axis order such as ``"ZXY"`` the rotation is
``R = R_Z(a0) @ R_X(a1) @ R_Y(a2)`` (intrinsic rotations, applied in the order the channels
are listed), with angles in radians.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._types import Array, ArrayLike, Float
from ..errors import ConfigurationError

__all__ = [
    "expmap_to_quaternion",
    "quaternion_to_expmap",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "expmap_to_matrix",
    "expmap_to_matrix_numpy",
    "matrix_to_expmap",
    "euler_to_matrix",
    "matrix_to_euler",
    "axis_angle_matrix",
    "quaternion_multiply",
    "make_expmap_continuous",
    "EULER_ORDERS",
]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}
SMALL_ANGLE = 1e-6


def _check_order(order: str) -> tuple[int, int, int]:
    order = order.upper()
    if order not in EULER_ORDERS:
        raise ConfigurationError(
            f"Euler axis order {order!r} is not one of {EULER_ORDERS} (three distinct axes)."
        )
    return _AXIS[order[0]], _AXIS[order[1]], _AXIS[order[2]]


def expmap_to_quaternion(r: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """Exponential map ``r = theta u`` to the unit quaternion ``(cos(theta/2), sin(theta/2) u)``."""
    r = jnp.asarray(r)
    theta2 = jnp.sum(r * r, axis=-1, keepdims=True)
    small = theta2 < SMALL_ANGLE**2
    safe2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe2)
    # sin(theta/2)/theta, with its Taylor series near 0.
    scale = jnp.where(small, 0.5 - theta2 / 48.0, jnp.sin(0.5 * theta) / theta)
    w = jnp.where(small, 1.0 - theta2 / 8.0, jnp.cos(0.5 * theta))
    return jnp.concatenate([w, scale * r], axis=-1)


def quaternion_to_expmap(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Unit quaternion to the exponential map with angle in ``[0, pi]`` (``q`` and ``-q`` agree)."""
    q = jnp.asarray(q)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    q = jnp.where(q[..., :1] < 0, -q, q)
    w = q[..., :1]
    v = q[..., 1:]
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = n2 < SMALL_ANGLE**2
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    # theta / |v| = 2 atan2(|v|, w) / |v|; near |v| = 0 it is 2/w (1 - |v|^2 / (3 w^2)).
    w_safe = jnp.where(small, w, 1.0)
    ratio = jnp.where(
        small, 2.0 / w_safe * (1.0 - n2 / (3.0 * w_safe**2)), 2.0 * jnp.arctan2(n, w) / n
    )
    return ratio * v


def quaternion_multiply(
    a: Float[ArrayLike, "... 4"], b: Float[ArrayLike, "... 4"]
) -> Float[Array, "... 4"]:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``)."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_to_matrix(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3 3"]:
    """Unit quaternion ``(w, x, y, z)`` to a rotation matrix (normalises ``q`` first)."""
    q = jnp.asarray(q)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(m: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 4"]:
    """Rotation matrix to unit quaternion with ``w >= 0`` (Shepperd's method, stable near pi)."""
    m = jnp.asarray(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate formulas; each is well conditioned when its pivot is the largest.
    pivots = jnp.stack([trace, m00, m11, m22], axis=-1)
    best = jnp.argmax(pivots, axis=-1)

    def cand(k):
        if k == 0:
            s = 2.0 * jnp.sqrt(jnp.maximum(1.0 + trace, 1e-12))
            return jnp.stack(
                [
                    0.25 * s,
                    (m[..., 2, 1] - m[..., 1, 2]) / s,
                    (m[..., 0, 2] - m[..., 2, 0]) / s,
                    (m[..., 1, 0] - m[..., 0, 1]) / s,
                ],
                axis=-1,
            )
        if k == 1:
            s = 2.0 * jnp.sqrt(jnp.maximum(1.0 + m00 - m11 - m22, 1e-12))
            return jnp.stack(
                [
                    (m[..., 2, 1] - m[..., 1, 2]) / s,
                    0.25 * s,
                    (m[..., 0, 1] + m[..., 1, 0]) / s,
                    (m[..., 0, 2] + m[..., 2, 0]) / s,
                ],
                axis=-1,
            )
        if k == 2:
            s = 2.0 * jnp.sqrt(jnp.maximum(1.0 - m00 + m11 - m22, 1e-12))
            return jnp.stack(
                [
                    (m[..., 0, 2] - m[..., 2, 0]) / s,
                    (m[..., 0, 1] + m[..., 1, 0]) / s,
                    0.25 * s,
                    (m[..., 1, 2] + m[..., 2, 1]) / s,
                ],
                axis=-1,
            )
        s = 2.0 * jnp.sqrt(jnp.maximum(1.0 - m00 - m11 + m22, 1e-12))
        return jnp.stack(
            [
                (m[..., 1, 0] - m[..., 0, 1]) / s,
                (m[..., 0, 2] + m[..., 2, 0]) / s,
                (m[..., 1, 2] + m[..., 2, 1]) / s,
                0.25 * s,
            ],
            axis=-1,
        )

    cands = jnp.stack([cand(k) for k in range(4)], axis=-2)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = jnp.where(q[..., :1] < 0, -q, q)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def expmap_to_matrix(r: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Exponential map to rotation matrix (Rodrigues' formula, series near angle 0)."""
    return _rodrigues(jnp.asarray(r), jnp)


def expmap_to_matrix_numpy(r) -> np.ndarray:
    """:func:`expmap_to_matrix` evaluated by numpy in float64 on the host (the same formula,
    nothing compiled): for host-side conversions of whole takes."""
    return _rodrigues(np.asarray(r, np.float64), np)


def _rodrigues(r, xp):
    theta2 = xp.sum(r * r, axis=-1)[..., None, None]
    small = theta2 < SMALL_ANGLE**2
    safe2 = xp.where(small, 1.0, theta2)
    theta = xp.sqrt(safe2)
    a = xp.where(small, 1.0 - theta2 / 6.0, xp.sin(theta) / theta)
    b = xp.where(small, 0.5 - theta2 / 24.0, (1.0 - xp.cos(theta)) / safe2)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    zero = xp.zeros_like(x)
    k = xp.stack(
        [xp.stack([zero, -z, y], -1), xp.stack([z, zero, -x], -1), xp.stack([-y, x, zero], -1)],
        axis=-2,
    )
    eye = xp.eye(3, dtype=k.dtype)
    return eye + a * k + b * (k @ k)


def matrix_to_expmap(m: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 3"]:
    """Rotation matrix to exponential map with angle in ``[0, pi]``."""
    return quaternion_to_expmap(matrix_to_quaternion(m))


def axis_angle_matrix(axis: int, angle: Float[ArrayLike, ...]) -> Float[Array, "... 3 3"]:
    """Rotation by ``angle`` (radians) about coordinate axis ``axis`` (0 = X, 1 = Y, 2 = Z)."""
    angle = jnp.asarray(angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    if axis == 0:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == 1:
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    elif axis == 2:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    else:
        raise ConfigurationError(f"axis must be 0, 1 or 2, got {axis!r}")
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(angles: Float[ArrayLike, "... 3"], order: str) -> Float[Array, "... 3 3"]:
    """Euler angles (radians) to matrix.

    ``R = R_{order[0]}(a0) @ R_{order[1]}(a1) @ R_{order[2]}(a2)``.
    """
    i, j, k = _check_order(order)
    angles = jnp.asarray(angles)
    return (
        axis_angle_matrix(i, angles[..., 0])
        @ axis_angle_matrix(j, angles[..., 1])
        @ axis_angle_matrix(k, angles[..., 2])
    )


def matrix_to_euler(m: Float[ArrayLike, "... 3 3"], order: str) -> Float[Array, "... 3"]:
    """Inverse of :func:`euler_to_matrix`; the middle angle lies in ``[-pi/2, pi/2]``.

    At gimbal lock (middle angle +-pi/2) the split between the first and last angle is not
    unique; the returned angles still rebuild the same matrix.
    """
    i, j, k = _check_order(order)
    m = jnp.asarray(m)
    # +1 for cyclic orders (XYZ, YZX, ZXY), -1 for the others.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    s_mid = sign * m[..., i, k]
    c_mid = jnp.sqrt(m[..., i, i] ** 2 + m[..., i, j] ** 2)
    mid = jnp.arctan2(s_mid, c_mid)
    locked = c_mid < 1e-6
    first = jnp.where(
        locked,
        jnp.arctan2(sign * m[..., k, j], m[..., j, j]),
        jnp.arctan2(-sign * m[..., j, k], m[..., k, k]),
    )
    last = jnp.where(locked, 0.0, jnp.arctan2(-sign * m[..., i, j], m[..., i, i]))
    return jnp.stack([first, mid, last], axis=-1)


def make_expmap_continuous(r: Float[ArrayLike, "frames *rest 3"]) -> Float[Array, "frames *rest 3"]:
    """Make a time series of exponential maps continuous (Grassia 1998, section 4).

    A rotation has the equivalent exponential maps ``(theta + 2 pi k) u`` for every integer
    ``k``. Frame by frame, this picks the equivalent closest (Euclidean) to the previous frame's
    chosen map, so that no jump of about ``2 pi`` appears where the angle crosses ``pi``. The
    first frame is kept as given. Every output frame is the same rotation as the input frame.
    """
    r = jnp.asarray(r)
    if r.shape[0] == 0:
        return r

    def step(prev, cur):
        theta = jnp.linalg.norm(cur, axis=-1, keepdims=True)
        prev_norm = jnp.linalg.norm(prev, axis=-1, keepdims=True)
        tiny = theta < 1e-8
        # A (near) identity rotation has no axis of its own: its equivalents are 2 pi k u for
        # any u, so borrow the previous frame's axis.
        u = jnp.where(
            tiny,
            prev / jnp.where(prev_norm < 1e-8, 1.0, prev_norm),
            cur / jnp.where(tiny, 1.0, theta),
        )
        along = jnp.sum(u * prev, axis=-1, keepdims=True)
        k0 = jnp.round((along - theta) / (2 * jnp.pi))
        best = cur
        best_d = jnp.sum((cur - prev) ** 2, axis=-1, keepdims=True)
        for dk in (-1.0, 0.0, 1.0):
            cand = cur + 2 * jnp.pi * (k0 + dk) * u
            d = jnp.sum((cand - prev) ** 2, axis=-1, keepdims=True)
            better = d < best_d
            best = jnp.where(better, cand, best)
            best_d = jnp.where(better, d, best_d)
        return best, best

    _, rest = lax.scan(step, r[0], r[1:])
    return jnp.concatenate([r[:1], rest], axis=0)


# Re-exported so that host code can call the conversions with numpy inputs under jit.
make_expmap_continuous = jax.jit(make_expmap_continuous)
