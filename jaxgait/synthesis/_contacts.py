"""Foot contacts inside the synthesis: the stance foot stays the lowest foot (issue 11).

MLPG smooths every exponential-map dimension on its own, but the feet's heights are a
non-linear function (forward kinematics) of a dozen of them at once. Extrapolated models
(Bandai-Namco groupA, elderly -> active, at interp -1 or 2) give poses whose stance foot is
more than 1 cm above the swinging one in 22-49 % of the frames, and the root rebuild then
carries the body on a foot in the air. :func:`enforce_contacts` moves the static trajectory
the least, in MLPG's own metric, that keeps the stance foot at or below the other:

.. math::
    \\min_c\\; \\tfrac12 (c - \\bar c)^\\top A (c - \\bar c)
    + \\tfrac\\lambda2 \\sum_{t,k} \\max(0, r_{tk}(c_t))^2

with ``A = W^T P W`` the precision of MLPG's trajectory density (the correction is smooth in
time, and goes to the dimensions and frames the model is least sure of), ``r_t1`` the height
of the stance foot's lowest sole point (virtual heel, toe, toe tip) above the other foot's, and
``r_t2`` the same for the lower of the ankle and toe joints, less ``joint_slack`` (a foot that
has just landed on its heel has its joints above the toes of the foot that pushes off), and
``lambda`` large (:data:`CONTACT_WEIGHT`: the constraints are nearly hard).

The fit is Gauss-Newton: each step linearises the violated residuals (their Jacobian ``G``, one
JVP per dimension for all frames at once), solves ``(A + lambda G^T G) u = -lambda G^T r_lin``
exactly, and keeps the best of a few step sizes along it (never a worse objective). ``A`` is
banded in time and diagonal over dimensions, ``G^T G`` block diagonal in time, so the system
is block-banded with blocks over the ``J`` dimensions the feet depend on (the rotations of the
root and of the legs' chains; the other dimensions do not move): a block ``L D L^T``
factorisation in one ``lax.scan``, ``O(frames * J^3)`` (:func:`solve_block_banded`), instead of
a dense ``frames * J`` system.

Measured (2026-12-24, tests/test_realdata.py, Bandai-Namco dataset-2, 10 takes per style, 8
steps, ``synthesize(contacts="auto")``, the reference pose on flat feet): the stance foot is the
lowest (within 1 cm) in 97-100 % of frames for every group at interp -1 .. 2 (groupA plain:
54 / 60 / 100 / 100 / 97 / 88 / 74 %), and the speeds stay increasing in interp; groupA's
speed at -1 rises from 0.17 to 0.34 m/s and at 2 falls from 2.22 to 2.07 m/s, the anchors
move by at most 3 %. At groupA's interp 2 the landing foot is flat 2-3 frames before the step
boundary while the stance toe lifts by 6 cm a frame: with ``lambda`` = 1e6 the last frame of
every other step keeps the stance toes 1.3-1.9 cm above the other foot (87 % of frames), so
``synthesize`` redoes a correction that leaves more than 1 cm with 10x and then 100x the
weight (:data:`CONTACT_WEIGHTS`, each from MLPG's trajectory), there reaching 100 %. It is a
local fit: on the models of ``notebooks/paper_experiments.py`` (8 EM iterations) groupA at 2
only goes from 87 to 89 %, and starting the larger weights from the smaller one's solution
(a continuation) stays at 87 % on both. A larger weight for every walk was measured and not
adopted: 1e8 everywhere makes groupB's speed at 2 fall below that at 1.5, while groupB needs
no more than 1e6. On the CMU walks
at their own models (no extrapolation) the correction changes the speed by -1 % to +9 % (it
was -3 % to +19 % while the virtual heel sank 4 cm into the floor at mid-stance, see
:func:`jaxgait.internal.fit_reference_frames`).
Hence not the default.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import inv
from .._types import Array, Float
from ..hsmm._mlpg import (
    _precision,  # MLPG's window-row precisions, zero on cut rows
    _shift,  # out[t] = x[t + k], zero outside
)
from ..motion._root import FootJoints, foot_joint_heights, foot_joints, foot_points

__all__ = ["enforce_contacts", "contact_residuals", "band_of_normal_equations",
           "solve_block_banded", "foot_chain_dims"]

CONTACT_WEIGHT = 1e6
"""``lambda`` (1/m^2): a residual of 1 mm costs 0.5, i.e. the constraint is nearly hard."""
CONTACT_WEIGHTS = (CONTACT_WEIGHT, 1e7, 1e8)
"""The weights ``synthesize(contacts=...)`` tries in turn, until the stance foot is within
:data:`CONTACT_TOLERANCE` of the other foot (the best try is kept)."""
JOINT_SLACK = 0.005
"""metres the stance foot's lowest joint may lie above the other foot's (heel strike)."""
CONTACT_TOLERANCE = 0.01
"""metres: ``synthesize(contacts="auto")`` corrects a walk whose stance foot is more than this
above the other foot in some frame (double support, both feet down, is a tie)."""
GAUSS_NEWTON_STEPS = 10
_STEP_SIZES = (1.0, 0.5, 0.25, 0.125, 0.0625)


def band_of_normal_equations(
    precision: Float[Array, "frames windows dims"], windows
) -> Float[Array, "frames band dims"]:
    """The band of ``A = W^T P W`` per dimension: ``out[t, j, d] = A_d[t, t + j]`` for
    ``j = 0 .. 2 h`` (``h`` the windows' largest half width), zero past the last frame.
    ``precision[t, k, d]`` is the precision of window ``k``'s row at frame ``t``, zero on rows
    with a tap outside the sequence (as in MLPG)."""
    half = max(len(w) // 2 for w in windows)
    n = precision.shape[0]
    band = jnp.zeros((n, 2 * half + 1) + precision.shape[2:], precision.dtype)
    for k, w in enumerate(windows):
        h = len(w) // 2
        for i, wi in enumerate(w):
            for m in range(i, len(w)):
                if wi == 0 or w[m] == 0:
                    continue
                # row tau of window k touches frames tau + i - h and tau + m - h: it adds
                # P[tau] w_i w_m to A[t, t + m - i] at t = tau + i - h
                band = band.at[:, m - i].add(wi * w[m] * _shift(precision[:, k], h - i))
    return band


def solve_block_banded(
    diag: Float[Array, "frames J J"], band: Float[Array, "frames p J"],
    rhs: Float[Array, "frames J"],
) -> Float[Array, "frames J"]:
    """Solve ``H u = rhs`` for a symmetric positive definite block-banded ``H``: dense
    diagonal blocks ``H[t, t] = diag[t]`` and diagonal off-diagonal blocks
    ``H[t, t + j] = H[t + j, t] = diag(band[t, j - 1])`` for ``j = 1 .. p``.

    Block ``L D L^T`` (``L`` unit lower block-banded) in one ``lax.scan`` over frames, then one
    forward and one backward substitution scan: ``O(frames * p^2 * J^3)``."""
    n, p, nj = band.shape
    dtype = diag.dtype
    eye = jnp.eye(nj, dtype=dtype)
    # sub[t, j - 1] = H[t, t - j] (its diagonal), zero for t - j < 0
    sub = jnp.stack([_shift(band[:, j - 1], -j) for j in range(1, p + 1)], axis=1)

    def factor(carry, x):
        rows, dinv = carry  # rows[j-1, m-1] = L[t-j, t-j-m]; dinv[j-1] = D[t-j]^-1
        h_tt, e = x
        prod = [None] * (p + 1)  # prod[j] = L[t, t-j] D[t-j]
        low = [None] * (p + 1)  # low[j] = L[t, t-j]
        for j in range(p, 0, -1):
            s = e[j - 1][:, None] * eye
            for i in range(j + 1, p + 1):
                s = s - prod[i] @ rows[j - 1, i - j - 1].T
            prod[j] = s
            low[j] = s @ dinv[j - 1]
        d = h_tt
        for j in range(1, p + 1):
            d = d - low[j] @ prod[j].T
        d_inv = inv(0.5 * (d + d.T))
        row = jnp.stack(low[1:])
        rows = jnp.concatenate([row[None], rows[:-1]], axis=0)
        dinv = jnp.concatenate([d_inv[None], dinv[:-1]], axis=0)
        return (rows, dinv), (row, d_inv)

    init = (jnp.zeros((p, p, nj, nj), dtype), jnp.zeros((p, nj, nj), dtype))
    _, (low, d_inv) = jax.lax.scan(factor, init, (diag, sub))  # (n, p, J, J), (n, J, J)

    def forward(zs, x):
        low_t, b_t = x  # zs[j-1] = z[t-j]
        z = b_t - jnp.einsum("jab,jb->a", low_t, zs)
        return jnp.concatenate([z[None], zs[:-1]], axis=0), z

    _, z = jax.lax.scan(forward, jnp.zeros((p, nj), dtype), (low, rhs))
    w = jnp.einsum("tab,tb->ta", d_inv, z)
    # up[t, j-1] = L[t+j, t] (zero past the end): the back substitution's blocks
    up = jnp.stack([_shift(low[:, j - 1], j) for j in range(1, p + 1)], axis=1)

    def backward(us, x):
        up_t, w_t = x  # us[j-1] = u[t+j]
        u = w_t - jnp.einsum("jba,jb->a", up_t, us)
        return jnp.concatenate([u[None], us[:-1]], axis=0), u

    _, u = jax.lax.scan(backward, jnp.zeros((p, nj), dtype), (up, w), reverse=True)
    return u


def foot_chain_dims(parents, end_site_parents, feet: FootJoints) -> np.ndarray:
    """The static-feature dimensions (``3 * joint + axis``) that move the feet: the rotations
    of every ancestor of the ankles, toes and toe tips, the root included (host side)."""
    joints: set[int] = set()
    for ankle, toe, tip in feet:
        ends = [ankle] + ([toe] if toe is not None else [])
        ends += [end_site_parents[tip]] if tip is not None else []
        for j in ends:
            while j >= 0:
                joints.add(int(j))
                j = int(parents[j])
    return np.asarray([3 * j + a for j in sorted(joints) for a in range(3)], dtype=np.int32)


def contact_residuals(model, feet: FootJoints, rotations, stance, joint_slack: float = JOINT_SLACK):
    """``(frames, 2)`` constraint values ``r`` (metres; ``r <= 0`` holds the contact): the
    stance foot's lowest sole point above the other foot's, and its lowest joint (ankle, toe)
    above the other foot's less ``joint_slack``. `stance` is `(frames, 2)` [left, right]
    weights (one-hot, or soft at the relaxed path's boundaries)."""
    pts = foot_points(model.parents, model.offsets, model.end_site_parents,
                      model.end_site_offsets, rotations, feet)
    sole = jnp.min(pts[..., 1], axis=-1)  # (frames, 2)
    joint = foot_joint_heights(model.parents, model.offsets, rotations, feet)  # (frames, 2)
    side = stance[:, 0] - stance[:, 1]  # +1: the left foot stands
    return jnp.stack([side * (sole[:, 0] - sole[:, 1]),
                      side * (joint[:, 0] - joint[:, 1]) - joint_slack], axis=-1)


def enforce_contacts(
    model,
    static: Float[Array, "frames static_feat"],
    variance: Float[Array, "frames feat"],
    stance: Float[Array, "frames 2"],
    n_valid: Array,
    *,
    steps: int = GAUSS_NEWTON_STEPS,
    weight: float = CONTACT_WEIGHT,
    joint_slack: float = JOINT_SLACK,
) -> Float[Array, "frames static_feat"]:
    """The static trajectory moved the least (in MLPG's metric ``A = W^T P W`` of the frame
    variances `variance`) so that the stance foot is the lowest foot (module docstring).

    `stance` `(frames, 2)` is the walk's stance weights; frames from `n_valid` on (padding) are
    left free. Frames that never violate a contact keep their trajectory unless a neighbour's
    correction reaches them through ``A``; a walk with no violation is returned unchanged."""
    feet = foot_joints(model.joint_names, model.parents, model.end_site_parents, feet=model.feet)
    n, f = variance.shape
    n_win = len(model.windows)
    d = f // n_win
    dims = foot_chain_dims(model.parents, model.end_site_parents, feet)
    precision = _precision(variance.reshape(n, n_win, d)[:, :, dims], model.windows)
    band = band_of_normal_equations(precision, model.windows)  # (n, p+1, J)
    in_walk = jnp.arange(n) < n_valid

    eye = jnp.eye(len(dims), dtype=band.dtype)

    def residuals(sub):  # (n, J) -> (n, 2)
        rot = static.at[:, dims].set(sub).reshape(n, -1, 3)
        return contact_residuals(model, feet, rot, stance, joint_slack)

    def linearised(sub):  # r (n, 2) and its Jacobian (n, 2, J): frame t's residuals depend on
        # frame t's dimensions only, so one JVP per dimension, every frame's tangent at once,
        # gives every frame's row (the primal computed once)
        r, jvp = jax.linearize(residuals, sub)
        g = jax.vmap(lambda e: jvp(jnp.broadcast_to(e, sub.shape)))(eye)
        return r, jnp.moveaxis(g, 0, -1)

    c_bar = static[:, dims]

    def merit(sub):
        u = sub - c_bar
        quad = jnp.sum(band[:, 0] * u * u)
        for j in range(1, band.shape[1]):
            quad = quad + 2.0 * jnp.sum(band[:, j] * u * _shift(u, j))
        r = jnp.where(in_walk[:, None], jax.nn.relu(residuals(sub)), 0.0)
        return 0.5 * quad + 0.5 * weight * jnp.sum(r * r)

    def gauss_newton(_, carry):
        sub, value = carry
        r, g = linearised(sub)
        active = (r > 0) & in_walk[:, None]
        u = sub - c_bar
        r_lin = jnp.where(active, r - jnp.einsum("tkj,tj->tk", g, u), 0.0)
        g = jnp.where(active[..., None], g, 0.0)
        diag = band[:, 0, :, None] * eye + weight * jnp.einsum("tki,tkj->tij", g, g)
        rhs = -weight * jnp.einsum("tkj,tk->tj", g, r_lin)
        step = c_bar + solve_block_banded(diag, band[:, 1:], rhs) - sub
        # backtracking on the merit: the best of the step sizes, kept only if it lowers it
        sizes = jnp.asarray(_STEP_SIZES, dtype=sub.dtype)
        values = jax.lax.map(lambda a: merit(sub + a * step), sizes)
        values = jnp.where(jnp.isfinite(values), values, jnp.inf)
        best = jnp.argmin(values)
        better = values[best] < value
        return (jnp.where(better, sub + sizes[best] * step, sub),
                jnp.where(better, values[best], value))

    sub, _ = jax.lax.fori_loop(0, steps, gauss_newton, (c_bar, merit(c_bar)))
    return static.at[:, dims].set(sub)
