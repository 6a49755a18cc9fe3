"""Forward kinematics against an independent per-joint numpy loop (scipy rotations)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgait import Motion, Skeleton, forward_kinematics
from jaxgait.internal import end_site_positions, world_transforms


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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_feet_chains_fk_matches_numpy_loop(seed):
    """The feet's forward kinematics of the root rebuild (``foot_points``: the one composition,
    ``compose_levels``, over the chains of the feet only) against the textbook loop: the toe
    joint and the toe tip of each foot, relative to the root, on random branching trees whose
    feet lie on chains of different depths (the full trees of test_fk_matches_numpy_loop
    exercise the gathers between levels)."""
    from jaxgait.internal import foot_points

    rng = np.random.default_rng(seed)
    skel = _random_skeleton(rng, n=12)
    rotvecs = rng.normal(size=(5, skel.n_joints, 3)) * 1.2
    ref, ref_ends = _numpy_fk(skel, np.zeros((5, 3)), rotvecs)
    toes = [skel.end_site_parents[0], skel.end_site_parents[1]]
    feet = tuple((skel.parents[t] if skel.parents[t] >= 0 else t, t, e)
                 for e, t in enumerate(toes))
    pts = np.asarray(foot_points(skel.parents, skel.offsets, skel.end_site_parents,
                                 skel.end_site_offsets, rotvecs, feet))
    for side, (_, toe, tip) in enumerate(feet):
        np.testing.assert_allclose(pts[:, side, 1], ref[:, toe], atol=1e-12)
        np.testing.assert_allclose(pts[:, side, 2], ref_ends[:, tip], atol=1e-12)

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


# ----------------------------------------------------------------------------------------------
# Motion.select_joints and normalize_heading


def _random_motion(rng, skel, n_frames=20):
    root = np.cumsum(rng.normal(size=(n_frames, 3)) * 0.05, axis=0)
    t = np.linspace(0, 2, n_frames)[:, None, None]
    phase = rng.normal(size=(1, skel.n_joints, 3))
    rot = rng.normal(size=(1, skel.n_joints, 3)) + 0.5 * np.sin(3 * t + phase)
    return Motion(skel, 30.0, root, rot)


def test_select_joints_exact_when_dropped_joints_do_not_move_kept_ones(rng):
    # 0 -> 1 -> 2 -> 3 and 0 -> 4 -> 5. Joint 2 (dropped) sits where joint 3 is (zero offset of
    # 3): its rotation changes 3's world rotation but not 3's position -> exact.
    offsets = rng.normal(size=(6, 3)) * 0.3
    offsets[3] = 0.0
    skel = Skeleton(
        [f"j{i}" for i in range(6)], [-1, 0, 1, 2, 0, 4], offsets,
        end_site_parents=(3, 5, 2), end_site_offsets=rng.normal(size=(3, 3)),
    )
    motion = _random_motion(rng, skel)
    sub = motion.select_joints(["j0", "j1", "j3", "j4"])  # drops j2 (inner) and j5 (leaf)
    assert sub.skeleton.names == ("j0", "j1", "j3", "j4")
    assert sub.skeleton.parents == (-1, 0, 1, 0)
    full = motion.positions()
    np.testing.assert_allclose(sub.positions(), full[:, [0, 1, 3, 4]], atol=1e-12)
    # World rotations of kept joints are kept too: the End Site under j3 lands where it did.
    ends_full = np.asarray(end_site_positions(skel, motion.root_positions, motion.rotations))
    ends_sub = np.asarray(end_site_positions(sub.skeleton, sub.root_positions, sub.rotations))
    assert sub.skeleton.end_site_parents == (2,)
    np.testing.assert_allclose(ends_sub[:, 0], ends_full[:, 0], atol=1e-12)
    assert np.max(np.linalg.norm(np.diff(sub.rotations, axis=0), axis=-1)) < 1.5


def test_select_joints_dropping_the_root_and_constant_inner_joint(rng):
    skel = Skeleton([f"j{i}" for i in range(4)], [-1, 0, 1, 2], rng.normal(size=(4, 3)))
    motion = _random_motion(rng, skel)
    rot = motion.rotations.copy()
    rot[:, 2] = rot[0, 2]  # the dropped inner joint is static: exact
    motion = Motion(skel, 30.0, motion.root_positions, rot)
    sub = motion.select_joints(["j1", "j3"])
    assert sub.skeleton.parents == (-1, 0)
    np.testing.assert_allclose(sub.positions(), motion.positions()[:, [1, 3]], atol=1e-12)


def test_select_joints_rejects_unrepresentable_drop(rng):
    from jaxgait.errors import ConfigurationError, ShapeError

    skel = Skeleton([f"j{i}" for i in range(3)], [-1, 0, 1], rng.normal(size=(3, 3)))
    motion = _random_motion(rng, skel)
    with pytest.raises(ConfigurationError, match="'j0' and 'j2'"):
        motion.select_joints(["j0", "j2"])
    approx = motion.select_joints(["j0", "j2"], max_position_error=np.inf)
    err = np.max(np.linalg.norm(approx.positions()[:, 1] - motion.positions()[:, 2], axis=-1))
    assert 1e-3 < err < 2 * np.linalg.norm(skel.offsets[2])
    with pytest.raises(ShapeError, match="no joint named 'nope'"):
        motion.select_joints(["j0", "nope"])
    two = Skeleton(["a", "b", "c"], [-1, 0, 0], rng.normal(size=(3, 3)))
    with pytest.raises(ConfigurationError, match="one tree"):
        _random_motion(rng, two).select_joints(["b", "c"])


@pytest.mark.parametrize("heading", [0.0, 0.7, np.pi, -2.0])
def test_normalize_heading_walks_along_plus_z_from_origin(heading, rng):
    from jaxgait import normalize_heading

    skel = _random_skeleton(rng, 5)
    n = 40
    forward = np.stack([np.sin(heading) * np.ones(n), np.zeros(n), np.cos(heading) * np.ones(n)], 1)
    root = np.array([3.0, 0.9, -2.0]) + np.linspace(0, 4, n)[:, None] * forward
    root += rng.normal(size=(n, 3)) * 0.01
    motion = Motion(skel, 30.0, root, rng.normal(size=(n, 5, 3)))
    out = normalize_heading(motion)
    p0, p1 = out.root_positions[0], out.root_positions[-1]
    np.testing.assert_allclose(p0[[0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(p0[1], root[0, 1])  # height kept
    np.testing.assert_allclose(p1[0], 0.0, atol=1e-12)
    assert p1[2] > 3.9
    # Every world position is the original one rotated about Y (a rigid motion): distances
    # between joints and heights are unchanged, and the rotation is the same for all frames.
    a, b = motion.positions(), out.positions()
    np.testing.assert_allclose(b[..., 1], a[..., 1], atol=1e-12)
    ref = Rotation.from_euler("y", -np.arctan2(root[-1, 0] - root[0, 0], root[-1, 2] - root[0, 2]))
    start = np.array([root[0, 0], 0, root[0, 2]])
    want = ref.apply((a - start).reshape(-1, 3)).reshape(a.shape)
    np.testing.assert_allclose(b, want, atol=1e-10)


@pytest.mark.parametrize("n_joints", [9, 64])
def test_host_positions_match_the_scipy_loop(rng, n_joints):
    """Motion.positions (numpy, nothing compiled) is the same FK as the scipy loop, for small
    and near-zero angles too (the series branch of Rodrigues' formula)."""
    skel = _random_skeleton(rng, n=n_joints)
    root = rng.normal(size=(7, 3))
    rotvecs = rng.normal(scale=0.8, size=(7, skel.n_joints, 3))
    rotvecs[0] = 1e-9 * rng.normal(size=(skel.n_joints, 3))
    rotvecs[1, : skel.n_joints // 2] = 0.0
    motion = Motion(skel, 30.0, root, rotvecs)
    got = motion.positions()
    assert isinstance(got, np.ndarray) and got.dtype == np.float64
    np.testing.assert_allclose(got, _numpy_fk(skel, root, rotvecs)[0], atol=1e-12)
