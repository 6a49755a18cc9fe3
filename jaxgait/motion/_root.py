"""Root trajectory from foot contacts (paper section 4), and stance-foot slip.

The models describe joint rotations only; the root's translation is rebuilt afterwards. The
step boundaries say which foot is in stance: in a step named after its swinging foot, the other
foot is on the ground and is the fixed reference until the swinging foot lands (the next step
boundary) and takes over. Forward kinematics on the model's skeleton, with the root at the
origin, gives every foot point relative to the root; the root moves so that the stance foot's
contact point stays where it is:

    root_xz[t] = root_xz[t-1] - sum_f stance[t-1, f] * (a_f[t] - a_f[t-1])_xz,

where ``a_f`` is foot ``f``'s contact point relative to the root and ``stance`` are the stance
weights of the interval (one-hot on the integer path, soft on the relaxed path). The contact
point of a foot is the soft-minimum-height blend of its candidate points (a virtual heel under
the ankle, the toe joint, the toe tip), so that the foot rolls heel -> ball -> toe without
sliding. The vertical position puts the lowest foot point of the body on the ground (y = 0):

    root_y[t] = -softmin_{f, k} (a_{f,k}[t])_y,

which cannot drift over steps (no stair climbing from accumulated errors) and is continuous at
foot switches. Everything is differentiable in the rotations, the offsets and the stance
weights.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._types import Array, ArrayLike, Bool, Float, Int
from ..errors import ShapeError
from ._feet import FootJoints, foot_joints
from ._kinematics import compose_levels
from ._rotations import SMALL_ANGLE

__all__ = ["foot_joints", "foot_points", "foot_joint_heights", "root_trajectory",
           "stance_foot_slip", "FootJoints", "treadmill_belt", "from_treadmill",
           "is_treadmill_walk", "TREADMILL_MIN_SPEED"]

_CONTACT_SOFTNESS = 0.001  # metres: temperature of the soft minimum over foot points


def _rodrigues_entries(x, y, z):
    """Rotation matrix entries ``R[i][k]`` of exponential maps with components ``x, y, z``
    (arrays of one shape): the formula of :func:`jaxgait.motion._rotations.expmap_to_matrix`,
    ``I + a K + b K^2``, written out entry by entry."""
    theta2 = x * x + y * y + z * z
    small = theta2 < SMALL_ANGLE**2
    safe2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
    k = ((None, -z, y), (z, None, -x), (-y, x, None))  # the cross-product matrix, None = 0
    kk = ((-(z * z) - y * y, y * x, z * x),
          (x * y, -(z * z) - x * x, z * y),
          (x * z, y * z, -(y * y) - x * x))
    return tuple(
        tuple((1.0 if i == j else 0.0) + (0.0 if k[i][j] is None else a * k[i][j])
              + b * kk[i][j] for j in range(3))
        for i in range(3)
    )


def _mat_vec(rot, v):
    return tuple(rot[i][0] * v[0] + rot[i][1] * v[1] + rot[i][2] * v[2] for i in range(3))


def _chain_transforms(parents, offsets, rotations, joints):
    """World rotations and positions (root at the origin) of ``joints`` (and their ancestors):
    :func:`jaxgait.motion._kinematics.compose_levels` over the feet's chains only, the local
    rotations' entries straight from the exponential maps (:func:`_rodrigues_entries`), each level
    computed once (an optimisation barrier: left fusable, XLA recomputed every ancestor once per
    use; measured for the feet of 56 walks: 45 ms, 6.5 ms with it).
    Returns ``{joint: (rot, pos)}``, a rotation a 3 x 3 nested tuple of `(frames,)` arrays.
    """
    def entries(level):
        r = rotations[:, level]
        return _rodrigues_entries(r[..., 0], r[..., 1], r[..., 2])

    levels = compose_levels(parents, entries, offsets, None, jnp, joints=joints,
                            barrier=lax.optimization_barrier)
    out = {}
    for level, rot, pos in levels:
        for n, j in enumerate(level):
            out[int(j)] = (tuple(tuple(e[..., n] for e in row) for row in rot),
                           tuple(e[..., n] for e in pos))
    return out


def _rest_positions(parents, offsets):
    """Rest-pose positions (root at the origin, every rotation the identity) of all joints."""
    pos = [None] * len(parents)
    for j, p in enumerate(parents):  # parents come before their children
        pos[j] = jnp.zeros_like(offsets[j]) if p < 0 else pos[p] + offsets[j]
    return pos


def foot_points(
    parents: tuple[int, ...],
    offsets: Float[ArrayLike, "joints 3"],
    end_site_parents: tuple[int, ...],
    end_site_offsets: Float[ArrayLike, "end_sites 3"],
    rotations: Float[ArrayLike, "frames joints 3"],
    feet: FootJoints,
) -> Float[Array, "frames 2 3 3"]:
    """Candidate contact points of each foot relative to the root: heel, toe, toe tip.

    The virtual heel lies under the ankle, ``heel = p_ankle + R_ankle @ (0, -h, 0)``, with ``h``
    the ankle's rest height above the lowest rest point of that foot (the rest pose stands on
    flat feet). A missing toe or tip repeats the last available point. Forward kinematics runs
    over the feet's chains only (:func:`_chain_transforms`).

    **Returns:** `(frames, 2, 3, 3)`: [left, right] x [heel, toe, tip] x xyz, root at the origin.
    """
    rotations = jnp.asarray(rotations)
    offsets = jnp.asarray(offsets).astype(rotations.dtype)
    es_off = jnp.asarray(end_site_offsets, dtype=rotations.dtype).reshape(-1, 3)
    parents = tuple(int(p) for p in parents)
    needed = []
    for ankle, toe, tip in feet:
        needed += [ankle] + ([toe] if toe is not None else [])
        needed += [end_site_parents[tip]] if tip is not None else []
    world = _chain_transforms(parents, offsets, rotations, needed)
    rest_pos = _rest_positions(parents, offsets)
    stack = lambda v: jnp.stack(v, axis=-1)  # noqa: E731  (frames,) x 3 -> (frames, 3)
    sides = []
    for ankle, toe, tip in feet:
        pts, rest = [], []
        if toe is not None:
            pts.append(stack(world[toe][1]))
            rest.append(rest_pos[toe])
        if tip is not None:
            par = end_site_parents[tip]
            rot, pos = world[par]
            step = _mat_vec(rot, (es_off[tip, 0], es_off[tip, 1], es_off[tip, 2]))
            pts.append(stack([pos[i] + step[i] for i in range(3)]))
            rest.append(rest_pos[par] + es_off[tip])
        lowest = jnp.min(jnp.stack([r[1] for r in rest])) if rest else rest_pos[ankle][1]
        h = rest_pos[ankle][1] - lowest
        rot, pos = world[ankle]
        step = _mat_vec(rot, (jnp.zeros_like(h), -h, jnp.zeros_like(h)))
        heel = stack([pos[i] + step[i] for i in range(3)])
        pts = [heel] + pts
        while len(pts) < 3:
            pts.append(pts[-1])
        sides.append(jnp.stack(pts, axis=1))
    return jnp.stack(sides, axis=1)


def foot_joint_heights(
    parents: tuple[int, ...],
    offsets: Float[ArrayLike, "joints 3"],
    rotations: Float[ArrayLike, "frames joints 3"],
    feet: FootJoints,
) -> Float[Array, "frames 2"]:
    """Height (Y, root at the origin) of the lower of each foot's ankle and toe joints:
    `(frames, 2)` [left, right] (the foot height that validation and the paper experiments
    compare; :func:`foot_points` gives the sole's points)."""
    rotations = jnp.asarray(rotations)
    offsets = jnp.asarray(offsets).astype(rotations.dtype)
    parents = tuple(int(p) for p in parents)
    joints = [[ankle] + ([toe] if toe is not None else []) for ankle, toe, _ in feet]
    world = _chain_transforms(parents, offsets, rotations, [j for side in joints for j in side])
    return jnp.stack([jnp.min(jnp.stack([world[j][1][1] for j in side]), axis=0)
                      for side in joints], axis=-1)


def _contact_weights(points: Float[Array, "frames 2 3 3"]) -> Float[Array, "frames 2 3"]:
    return jax.nn.softmax(-points[..., 1] / _CONTACT_SOFTNESS, axis=-1)


def root_trajectory(
    points: Float[ArrayLike, "frames 2 3 3"],
    stance: Float[ArrayLike, "frames 2"],
) -> Float[Array, "frames 3"]:
    """The root's world position from the feet's contact points and the stance weights.

    ``root_xz[0] = 0``; ``root_xz[t] = root_xz[t-1] - sum_f stance[t-1, f] * delta a_f[t]`` with
    ``a_f`` the contact point of foot ``f`` (soft-min-height blend of its candidate points, the
    blend weights taken at frame ``t-1``), and ``root_y[t] = -softmin(all foot point heights)``.

    **Arguments:**

    - `points`: `(frames, 2, 3, 3)` foot points relative to the root (:func:`foot_points`).
    - `stance`: `(frames, 2)` stance weight of [left, right] (rows sum to one); row ``t`` is the
      stance during the interval from frame ``t`` to ``t + 1``.

    **Returns:** `(frames, 3)` root positions in metres.

    ```python
    points = jnp.zeros((30, 2, 3, 3)).at[..., 1].set(-0.9)    # heel, toe, tip 0.9 m below the root
    points = points.at[:, 1, :, 2].set(-jnp.linspace(0.0, 0.5, 30)[:, None])  # right foot recedes
    stance = jnp.tile(jnp.array([0.0, 1.0]), (30, 1))       # the right foot carries the body
    root = root_trajectory(points, stance)                  # (30, 3): 0.5 m forward, 0.9 m high
    ```
    """
    points = jnp.asarray(points)
    stance = jnp.asarray(stance, dtype=points.dtype)
    if points.ndim != 4 or points.shape[1:3] != (2, 3) or stance.shape != points.shape[:1] + (2,):
        raise ShapeError(
            f"root_trajectory needs points (frames, 2, 3, 3) and stance (frames, 2); got "
            f"{points.shape} and {stance.shape}"
        )
    w = _contact_weights(points)  # (T, 2, 3)
    delta = points[1:] - points[:-1]  # (T-1, 2, 3, 3)
    anchor_step = jnp.einsum("tfk,tfkc->tfc", w[:-1], delta)  # contact-point motion per foot
    root_step = -jnp.einsum("tf,tfc->tc", stance[:-1], anchor_step)
    horizontal = jnp.concatenate(
        [jnp.zeros((1, 3), points.dtype), jnp.cumsum(root_step, axis=0)], axis=0
    )
    heights = points[..., 1].reshape(points.shape[0], -1)
    lowest = -_CONTACT_SOFTNESS * jax.nn.logsumexp(-heights / _CONTACT_SOFTNESS, axis=-1)
    return horizontal.at[:, 1].set(-lowest)


def stance_from_boundaries(
    step_ends: Float[ArrayLike, " steps"],
    swing_is_left: Bool[ArrayLike, " steps"],
    n_frames: int,
    temperature: float | None = None,
) -> Float[Array, "frames 2"]:
    """Stance weights ``(frames, 2)`` [left, right] of a walk from its step end times.

    Step ``i`` covers times ``[step_ends[i-1], step_ends[i])`` (``step_ends[-1]`` is open: frames
    after the walk stay in the last step); its stance foot is the one that does not swing. Row
    ``t`` describes the interval ``[t, t + 1)``, evaluated at its middle ``t + 0.5``: with
    ``temperature=None`` it is one-hot, otherwise the step memberships are
    ``sigmoid((t + 0.5 - start) / T) - sigmoid((t + 0.5 - end) / T)`` (soft boundaries).
    """
    ends = jnp.asarray(step_ends)
    dtype = ends.dtype if jnp.issubdtype(ends.dtype, jnp.floating) else jnp.float32
    resp = boundary_responsibilities(ends.astype(dtype), n_frames, temperature, offset=0.5)
    left_stance = jnp.where(jnp.asarray(swing_is_left), 0.0, 1.0).astype(dtype)
    left = resp @ left_stance
    return jnp.stack([left, 1.0 - left], axis=-1)


def boundary_responsibilities(
    ends: Float[Array, " segments"], n_frames: int, temperature: float | None, offset: float = 0.5
) -> Float[Array, "frames segments"]:
    """Frame-to-segment memberships for segments ending at cumulative times ``ends``.

    Segment ``s`` covers ``[ends[s-1], ends[s])`` (the first starts at 0, the last is open
    ended), evaluated at ``t + offset``. Hard (one-hot) when ``temperature`` is None; otherwise
    ``sigmoid((t + offset - ends[s-1]) / T) - sigmoid((t + offset - ends[s]) / T)``, which sums
    to one over segments exactly (the sum telescopes).
    """
    t = jnp.arange(n_frames, dtype=ends.dtype)[:, None] + offset
    inner = ends[:-1][None, :]
    if temperature is None:
        above = (t >= inner).astype(ends.dtype)  # (T, S-1): has passed the end of segment s
    else:
        above = jax.nn.sigmoid((t - inner) / temperature)
    ones = jnp.ones((n_frames, 1), ends.dtype)
    zeros = jnp.zeros((n_frames, 1), ends.dtype)
    start = jnp.concatenate([ones, above], axis=1)  # started segment s
    finished = jnp.concatenate([above, zeros], axis=1)
    return start - finished


def stance_foot_slip(
    candidates: Float[ArrayLike, "frames 2 points 3"],
    boundaries: Int[ArrayLike, " steps_plus_1"],
    swing_is_left: Bool[ArrayLike, " steps"],
) -> np.ndarray:
    """Horizontal slip of the stance foot in each step, metres (host side, numpy).

    For every frame of step ``i`` the stance foot's lowest candidate point (world coordinates,
    e.g. heel, toe joint and toe tip) is found, and the horizontal distance that same point moves
    to the next frame is summed over the step. A foot that rolls on the ground without sliding
    gives ~0; a skating foot gives its skating distance.

    **Arguments:**

    - `candidates`: `(frames, 2, points, 3)` world positions of [left, right] foot points.
    - `boundaries`: `(steps + 1,)` step boundaries.
    - `swing_is_left`: `(steps,)` True where the left foot swings (the right one is in stance).

    **Returns:** `(steps,)` slip per step.
    """
    pts = np.asarray(candidates, dtype=np.float64)
    b = np.asarray(boundaries, dtype=int)
    swing = np.asarray(swing_is_left, dtype=bool)
    slips = []
    for i in range(len(b) - 1):
        f = 1 if swing[i] else 0
        seg = pts[b[i]: min(b[i + 1] + 1, pts.shape[0]), f]
        if seg.shape[0] < 2:
            slips.append(0.0)
            continue
        k = np.argmin(seg[:-1, :, 1], axis=1)
        idx = np.arange(seg.shape[0] - 1)
        move = seg[idx + 1, k] - seg[idx, k]
        slips.append(float(np.sum(np.hypot(move[:, 0], move[:, 2]))))
    return np.asarray(slips)


# ----------------------------------------------------------------------------- treadmills
TREADMILL_MIN_SPEED = 0.2
"""m/s: :func:`is_treadmill_walk` calls a walk a treadmill (or in-place) walk when its stance
foot moves at more than this, and more than twice as fast as its root travels. Over the floor
the stance foot's lowest joint creeps by 0.00-0.16 m/s (all 104 walks of ../shared/data,
2026-12-24: the capture's foot slip), a treadmill's belt runs at walking speed."""


def _contact_joints(fj: FootJoints) -> list[list[int]]:
    """Each foot's ankle and (when there is one) toe joint."""
    return [[j for j in (ankle, toe) if j is not None] for ankle, toe, _ in fj]


def _feet_of(motion, feet) -> FootJoints:
    skel = motion.skeleton
    return foot_joints(skel.names, skel.parents, skel.end_site_parents, feet=feet)


def treadmill_belt(motion, *, feet=None) -> np.ndarray:
    """The belt velocity ``(v_x, v_z)`` (m/s, horizontal, in the motion's world axes) under a
    walk.

    Overground the stance foot stands still; on a treadmill, or in an animation exported "in
    place" (the root's travel removed), it rides a belt. In every frame the lowest of the
    feet's ankle and toe joints is the contact, and its horizontal velocity (the same joint
    from that frame to the next) is the belt's there; the median over the frames is robust to
    heel strikes, toe-offs and the swing foot's dips (a take that mostly stands has a median
    of standing feet: 0). About 0 for a walk recorded overground.

    **Arguments:** `motion`: a :class:`jaxgait.Motion` (Y up, metres); `feet`: the foot joints
    override of :func:`jaxgait.foot_joints`.

    **Returns:** `(2,)` float64, the x and z components.
    """
    if motion.n_frames < 2:
        return np.zeros(2)
    joints = [j for side in _contact_joints(_feet_of(motion, feet)) for j in side]
    pos = motion.positions()[:, joints]  # (frames, candidates, 3)
    lowest = np.argmin(pos[:-1, :, 1], axis=1)
    rows = np.arange(motion.n_frames - 1)
    step = pos[1:][rows, lowest][:, [0, 2]] - pos[:-1][rows, lowest][:, [0, 2]]
    return np.median(step, axis=0) * float(motion.fps)


def _root_travel(motion, window_s: float = 1.0) -> float:
    """m/s: the median horizontal speed of the root over windows of `window_s` (the whole
    take when shorter): its travel along the path, not its net displacement (a figure-eight
    comes back to its start), with the sway of each step averaged out."""
    root = np.asarray(motion.root_positions, dtype=np.float64)[:, [0, 2]]
    w = min(max(1, int(round(window_s * motion.fps))), motion.n_frames - 1)
    if w < 1:
        return 0.0
    return float(np.median(np.linalg.norm(root[w:] - root[:-w], axis=1))) * motion.fps / w


def is_treadmill_walk(motion, belt=None, *, feet=None) -> bool:
    """Whether `motion` was recorded on a treadmill (or exported in place): its belt
    (:func:`treadmill_belt`) moves at more than :data:`TREADMILL_MIN_SPEED` and more than
    twice as fast as the root travels (its median speed over 1 s windows)."""
    if motion.n_frames < 2:
        return False
    belt = treadmill_belt(motion, feet=feet) if belt is None else np.asarray(belt, float)
    speed = float(np.hypot(*belt))
    return speed > TREADMILL_MIN_SPEED and speed > 2.0 * _root_travel(motion)


def _belt_strikes(motion, contact, forward) -> list[tuple[int, int]]:
    """``[(frame, foot), ...]`` heel strikes of a walk on a belt: a foot strikes where it
    reaches furthest ahead of the root along the walking direction `forward` (the maximum
    over +-0.2 s, in the upper half of its range), strikes alternating."""
    pos = motion.positions()
    root = np.asarray(motion.root_positions, dtype=np.float64)
    w = max(1, int(round(0.2 * motion.fps)))
    strikes = []
    for side, joints in enumerate(contact):
        reach = (pos[:, joints[0], :] - root)[:, [0, 2]] @ forward
        lo, hi = np.percentile(reach, [10, 90])
        for t in range(1, motion.n_frames - 1):
            seg = reach[max(0, t - w):t + w + 1]
            if reach[t] == seg.max() and reach[t] > 0.5 * (lo + hi) and reach[t] > reach[t - 1]:
                strikes.append((t, side, float(reach[t])))
    strikes.sort()
    out: list[tuple[int, int, float]] = []
    for s in strikes:  # alternate: of two strikes of one foot in a row, the further one
        if out and out[-1][1] == s[1]:
            if s[2] > out[-1][2]:
                out[-1] = s
            continue
        out.append(s)
    return [(t, side) for t, side, _ in out]


def from_treadmill(motion, belt=None, *, feet=None):
    """The overground walk of a treadmill (or in-place) walk: the root moved so that the
    stance foot stands, the rotations unchanged.

    The belt's velocity (`belt`, or :func:`treadmill_belt`) gives the walking direction. A
    foot strikes the belt where it reaches furthest ahead of the root, and takes the stance
    over at the first frame from there on where it is down and moves with the other foot
    (double support on the belt); the root is then rebuilt from the stance feet as synthesis
    rebuilds it (:func:`jaxgait.root_trajectory`: the stance foot's contact point, a soft
    minimum of a virtual heel, the toe and the toe tip, stands still), the body's kinematics
    unchanged.
    That follows a belt whose speed varies from step to step, the body's sway over it, and an
    in-place export whose root is held at one point (where the stance foot's speed varies
    within each step). A walk with fewer than two strikes is moved by ``-belt * t`` instead.

    **Arguments:** `motion`: a :class:`jaxgait.Motion` (Y up, metres); `belt`: ``(v_x, v_z)``
    m/s (default: :func:`treadmill_belt` of the motion); `feet`: the foot joints override.

    **Returns:** the :class:`jaxgait.Motion` with the new root positions.

    ```python
    import dataclasses
    # a recorded walk exported "in place": its root held above the origin
    in_place = dataclasses.replace(motion, root_positions=motion.root_positions * [0, 1, 0])
    jaxgait.is_treadmill_walk(in_place)      # True: its stance feet ride a belt
    walk = jaxgait.from_treadmill(in_place)
    jaxgait.walking_speed(walk)              # the walk's own speed (not 0)
    ```
    """
    from dataclasses import replace

    belt = treadmill_belt(motion, feet=feet) if belt is None else np.asarray(belt, float)
    if belt.shape != (2,) or not np.isfinite(belt).all():
        raise ShapeError(f"belt must be a finite (v_x, v_z) pair in m/s, got {belt!r}")
    n = motion.n_frames
    root = np.array(motion.root_positions, dtype=np.float64, copy=True)
    speed = float(np.hypot(*belt))
    fj = _feet_of(motion, feet)
    strikes = (_belt_strikes(motion, _contact_joints(fj), -belt / speed)
               if speed > 1e-9 and n > 2 else [])
    if len(strikes) < 2:
        t = np.arange(n) / float(motion.fps)
        root[:, [0, 2]] -= np.outer(t, belt)
    else:
        skel = motion.skeleton
        # world contact points of each foot: a virtual heel under the ankle, toe, toe tip
        rel = np.asarray(foot_points(skel.parents, skel.offsets, skel.end_site_parents,
                                     skel.end_site_offsets, motion.rotations, fj), np.float64)
        pts = rel + np.asarray(motion.root_positions, np.float64)[:, None, None, :]

        def velocity(side, t):  # (2,): the motion from t to t + 1 of its contact point that
            # stays lowest over both frames (the pivot: not the heel that lifts, nor the toe
            # that comes down)
            k = int(np.argmin(np.maximum(pts[t, side, :, 1], pts[t + 1, side, :, 1])))
            return pts[t + 1, side, k, [0, 2]] - pts[t, side, k, [0, 2]]

        # the furthest reach comes a frame or so before the foot lands: the stance passes to
        # it at the first frame from there on where it is down (within 1 cm of the other
        # foot's lowest point) and moves with the other foot (both on the belt: double
        # support), at most 0.2 s later
        wait = max(1, int(round(0.2 * motion.fps)))
        switches = []
        for t_peak, side in strikes:
            # no match: 0.05 s after the reach, unless the take ends first (then it has not
            # landed within the take)
            t_on = t_peak + max(1, int(round(0.05 * motion.fps)))
            for t in range(t_peak, min(t_peak + wait, n - 1)):
                old = velocity(1 - side, t)
                down = pts[t, side, :, 1].min() <= pts[t, 1 - side, :, 1].min() + 0.01
                if down and np.linalg.norm(velocity(side, t) - old) <= 0.25 * np.linalg.norm(old):
                    t_on = t
                    break
            else:
                if t_peak + wait >= n - 1:
                    continue
            switches.append((t_on, side))
        # the root rebuilt from the stance feet exactly as synthesis rebuilds it
        # (root_trajectory: the stance foot's soft-lowest contact point stands), from where
        # it started
        stance = np.full(n, 1 - strikes[0][1])  # before the first strike: the other foot
        for (t0, side), nxt in zip(switches, [*switches[1:], (n, -1)]):
            stance[t0:nxt[0]] = side
        rebuilt = np.asarray(root_trajectory(rel, np.eye(2)[stance]), np.float64)
        root[:, [0, 2]] = root[0, [0, 2]] + rebuilt[:, [0, 2]]
    return replace(motion, root_positions=root.astype(motion.root_positions.dtype))
