"""Forward kinematics against an independent per-joint numpy loop (scipy rotations)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from jaxgait import Motion, Skeleton, forward_kinematics
from jaxgait._kinematics import end_site_positions, world_transforms


def _random_skeleton(rng, n=9):
    # A branching tree: joint j's parent is any earlier joint.
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n)]
    offsets = rng.normal(size=(n, 3)) * 0.2
    return Skeleton(
        names=[f"j{j}" for j in range(n)],
        parents=parents,
        offsets=offsets,
        end_site_parents=(n - 1, 2),
        end_site_offsets=rng.normal(size=(2, 3)) * 0.1,
    )


def _numpy_fk(skel, root, rotvecs):
    """Joint by joint, frame by frame: the textbook recursion."""
    n_frames, n_joints = rotvecs.shape[:2]
    pos = np.zeros((n_frames, n_joints, 3))
    ends = np.zeros((n_frames, len(skel.end_site_parents), 3))
    for t in range(n_frames):
        world = [None] * n_joints
        for j in range(n_joints):
            local = Rotation.from_rotvec(rotvecs[t, j]).as_matrix()
            p = skel.parents[j]
            if p < 0:
                world[j] = local
                pos[t, j] = root[t]
            else:
                world[j] = world[p] @ local
                pos[t, j] = pos[t, p] + world[p] @ skel.offsets[j]
        for e, p in enumerate(skel.end_site_parents):
            ends[t, e] = pos[t, p] + world[p] @ skel.end_site_offsets[e]
    return pos, ends


def test_fk_matches_numpy_loop(rng):
    skel = _random_skeleton(rng)
    root = rng.normal(size=(7, 3))
    rotvecs = rng.normal(size=(7, skel.n_joints, 3)) * 1.5
    ref, ref_ends = _numpy_fk(skel, root, rotvecs)
    np.testing.assert_allclose(forward_kinematics(skel, root, rotvecs), ref, atol=1e-12)
    np.testing.assert_allclose(end_site_positions(skel, root, rotvecs), ref_ends, atol=1e-12)
    jitted = jax.jit(lambda r, q: forward_kinematics(skel, r, q))
    np.testing.assert_allclose(jitted(root, rotvecs), ref, atol=1e-12)
    motion = Motion(skel, 30.0, root, rotvecs)
    np.testing.assert_allclose(motion.positions(), ref, atol=1e-12)
    # World rotations too.
    rot_w, _ = world_transforms(skel.parents, skel.offsets, root, rotvecs)
    r0 = Rotation.from_rotvec(rotvecs[3, 0]).as_matrix()
    np.testing.assert_allclose(rot_w[3, 0], r0, atol=1e-12)


def test_fk_keeps_float32_and_vmaps(rng):
    skel = _random_skeleton(rng, 5)
    root = jnp.asarray(rng.normal(size=(3, 4, 3)), jnp.float32)
    rotvecs = jnp.asarray(rng.normal(size=(3, 4, 5, 3)), jnp.float32)
    out = jax.vmap(lambda r, q: forward_kinematics(skel, r, q))(root, rotvecs)
    assert out.dtype == jnp.float32
    for b in range(3):
        ref, _ = _numpy_fk(skel, np.asarray(root[b], float), np.asarray(rotvecs[b], float))
        np.testing.assert_allclose(out[b], ref, atol=1e-5)


def test_fk_gradient_matches_finite_differences(rng):
    skel = _random_skeleton(rng, 6)
    root = rng.normal(size=(2, 3))
    rotvecs = rng.normal(size=(2, 6, 3))
    rotvecs[1, 2] = 0.0  # gradient at the identity rotation must be finite and right
    w = rng.normal(size=(2, 6, 3))

    def loss(q, offsets):
        return jnp.sum(world_transforms(skel.parents, offsets, root, q)[1] * w)

    g_rot, g_off = jax.grad(loss, argnums=(0, 1))(jnp.asarray(rotvecs), jnp.asarray(skel.offsets))
    assert np.all(np.isfinite(g_rot))
    eps = 1e-6
    for idx in [(0, 0, 0), (1, 2, 1), (1, 2, 2), (0, 4, 2), (1, 5, 0)]:
        d = np.zeros_like(rotvecs)
        d[idx] = eps
        fd = (loss(rotvecs + d, skel.offsets) - loss(rotvecs - d, skel.offsets)) / (2 * eps)
        np.testing.assert_allclose(g_rot[idx], fd, rtol=1e-6, atol=1e-8)
    d = np.zeros_like(skel.offsets)
    d[3, 1] = eps
    fd = (loss(rotvecs, skel.offsets + d) - loss(rotvecs, skel.offsets - d)) / (2 * eps)
    np.testing.assert_allclose(g_off[3, 1], fd, rtol=1e-6, atol=1e-8)


def test_float32_motion_with_float64_skeleton_stays_float32(rng):
    import warnings

    skel = _random_skeleton(rng, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = forward_kinematics(
            skel, jnp.zeros((2, 3), jnp.float32), jnp.zeros((2, 4, 3), jnp.float32)
        )
        ends = end_site_positions(
            skel, jnp.zeros((2, 3), jnp.float32), jnp.zeros((2, 4, 3), jnp.float32)
        )
    assert out.dtype == jnp.float32 and ends.dtype == jnp.float32
