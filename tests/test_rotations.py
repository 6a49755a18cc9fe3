"""Rotation conversions against scipy.spatial.transform.Rotation (an independent implementation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgait import (
    euler_to_matrix,
    expmap_to_matrix,
    expmap_to_quaternion,
    make_expmap_continuous,
    matrix_to_euler,
    matrix_to_expmap,
    matrix_to_quaternion,
    quaternion_to_expmap,
    quaternion_to_matrix,
)
from jaxgait.errors import ConfigurationError
from jaxgait.internal import EULER_ORDERS, quaternion_multiply


def _random_rotvecs(rng, n):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, np.pi, size=(n, 1))


def _special_rotvecs(rng):
    """Angles at and near 0 and pi, where naive formulas lose precision."""
    axis = rng.normal(size=(6, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-12, 1e-7, 1e-4, np.pi - 1e-9, np.pi - 1e-5])
    coord = np.eye(3) * (np.pi - 1e-10)
    return np.concatenate([axis * angles[:, None], coord, np.zeros((1, 3))])


def test_expmap_to_matrix_and_quaternion_match_scipy(rng):
    r = np.concatenate([_random_rotvecs(rng, 200), _special_rotvecs(rng)])
    ref = Rotation.from_rotvec(r)
    np.testing.assert_allclose(expmap_to_matrix(r), ref.as_matrix(), atol=1e-12)
    q = np.array(expmap_to_quaternion(r))
    xyzw = ref.as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    # Same rotation up to the sign of the quaternion; our w is >= 0 for angles <= pi.
    sign = np.sign(np.sum(q * wxyz, axis=1, keepdims=True))
    np.testing.assert_allclose(q, sign * wxyz, atol=1e-12)
    assert np.all(q[:, 0] >= -1e-12)


def test_quaternion_order_is_scalar_first():
    # 90 degrees about +Z: (w, x, y, z) = (cos 45, 0, 0, sin 45).
    q = expmap_to_quaternion(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    m = quaternion_to_matrix(np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)]))
    np.testing.assert_allclose(np.asarray(m) @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)


def test_matrix_to_expmap_and_quaternion_roundtrip(rng):
    r = np.concatenate([_random_rotvecs(rng, 200), _special_rotvecs(rng)])
    m = Rotation.from_rotvec(r).as_matrix()
    back = np.array(matrix_to_expmap(m))
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), m, atol=1e-9)
    # The angle is in [0, pi] and equals scipy's.
    np.testing.assert_allclose(
        np.linalg.norm(back, axis=1), Rotation.from_matrix(m).magnitude(), atol=1e-6
    )
    # Away from pi (where r and -r are the same rotation) the exp map itself is recovered.
    ok = np.linalg.norm(r, axis=1) < np.pi - 1e-3
    np.testing.assert_allclose(back[ok], r[ok], atol=1e-9)
    q = np.array(matrix_to_quaternion(m))
    np.testing.assert_allclose(quaternion_to_matrix(q), m, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_expmap(q), back, atol=1e-9)


def test_quaternion_multiply_matches_matrix_product(rng):
    a, b = _random_rotvecs(rng, 50), _random_rotvecs(rng, 50)
    qa, qb = expmap_to_quaternion(a), expmap_to_quaternion(b)
    prod = quaternion_to_matrix(quaternion_multiply(qa, qb))
    ref = (Rotation.from_rotvec(a) * Rotation.from_rotvec(b)).as_matrix()
    np.testing.assert_allclose(prod, ref, atol=1e-12)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_euler_matches_scipy_intrinsic(order, rng):
    angles = rng.uniform(-np.pi, np.pi, size=(300, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2, np.pi / 2, size=300)
    # Include gimbal lock and the identity.
    angles[0] = [0.3, np.pi / 2, -0.2]
    angles[1] = [0.3, -np.pi / 2, 0.5]
    angles[2] = 0.0
    ref = Rotation.from_euler(order.upper(), angles).as_matrix()  # upper case = intrinsic
    m = np.array(euler_to_matrix(angles, order))
    np.testing.assert_allclose(m, ref, atol=1e-12)
    back = np.array(matrix_to_euler(m, order))
    np.testing.assert_allclose(euler_to_matrix(back, order), ref, atol=1e-6)
    assert np.all(np.abs(back[:, 1]) <= np.pi / 2 + 1e-12)
    # Away from gimbal lock the angles themselves come back.
    free = np.abs(np.abs(angles[:, 1]) - np.pi / 2) > 1e-3
    np.testing.assert_allclose(back[free], angles[free], atol=1e-9)
    lower = np.array(euler_to_matrix(angles, order.lower()))
    np.testing.assert_allclose(lower, m, atol=0)


def test_bad_euler_order_raises():
    with pytest.raises(ConfigurationError, match="XXY"):
        euler_to_matrix(np.zeros(3), "XXY")


def _fd_grad(f, x, eps=1e-6):
    g = np.zeros_like(x)
    for i in range(x.size):
        d = np.zeros_like(x)
        d.flat[i] = eps
        g.flat[i] = (f(x + d) - f(x - d)) / (2 * eps)
    return g


@pytest.mark.parametrize(
    "point", [np.zeros(3), np.array([1e-9, -2e-9, 0.5e-9]), np.array([0.3, -0.2, 0.9])]
)
def test_gradients_finite_and_correct_near_zero(point):
    w = np.array([[0.3, -1.2, 0.7], [2.0, 0.1, -0.4], [0.5, 0.5, 1.5]])

    def f_mat(r):
        return jnp.sum(expmap_to_matrix(r) * w)

    def f_quat(r):
        return jnp.sum(expmap_to_quaternion(r) * jnp.array([0.2, 1.0, -0.7, 0.4]))

    for f in (f_mat, f_quat):
        g = np.array(jax.grad(f)(jnp.asarray(point)))
        assert np.all(np.isfinite(g))
        fd = _fd_grad(lambda x: float(f(jnp.asarray(x))), point)
        np.testing.assert_allclose(g, fd, atol=1e-7)

    # Inverse direction at the identity: d expmap / d quaternion is finite.
    def f_log(v):
        q = jnp.concatenate([jnp.ones(1), v])
        return jnp.sum(quaternion_to_expmap(q) * jnp.array([1.0, -2.0, 0.5]))

    v0 = point[:3] * 0.5
    g = np.array(jax.grad(f_log)(jnp.asarray(v0)))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, _fd_grad(lambda x: float(f_log(jnp.asarray(x))), v0), atol=1e-6)


def test_float32_is_kept():
    r = jnp.ones((4, 3), jnp.float32) * 0.1
    assert expmap_to_matrix(r).dtype == jnp.float32
    assert matrix_to_expmap(expmap_to_matrix(r)).dtype == jnp.float32
    assert euler_to_matrix(r, "ZXY").dtype == jnp.float32


def test_make_expmap_continuous_removes_2pi_jumps(rng):
    # A joint spinning twice about a tilted axis, plus a second joint with a generic wobble.
    t = np.linspace(0.0, 4 * np.pi, 241)
    axis = np.array([0.3, 0.9, -0.3])
    axis /= np.linalg.norm(axis)
    spin = t[:, None] * axis
    wobble = 0.3 * np.sin(t)[:, None] * np.array([1.0, 0.0, 0.0]) + np.array([0.0, 0.2, 0.0])
    true = np.stack([spin, wobble], axis=1)  # (T, 2, 3), continuous
    wrapped = np.array(matrix_to_expmap(Rotation.from_rotvec(true.reshape(-1, 3)).as_matrix()))
    wrapped = wrapped.reshape(true.shape)
    assert np.max(np.abs(np.diff(wrapped, axis=0))) > 5.0  # the wrapped series jumps
    out = np.array(make_expmap_continuous(wrapped))
    # Same rotation in every frame ...
    np.testing.assert_allclose(
        Rotation.from_rotvec(out.reshape(-1, 3)).as_matrix(),
        Rotation.from_rotvec(true.reshape(-1, 3)).as_matrix(),
        atol=1e-9,
    )
    # ... and no jumps: equal to the continuous truth (first frame agrees).
    np.testing.assert_allclose(out, true, atol=1e-8)
    np.testing.assert_array_equal(out[0], wrapped[0])


def test_host_conversions_of_takes_compile_once_per_length_bucket(rng):
    """Converting takes of many lengths (the database's host-side exp maps, ``on_frames``)
    compiles once per power-of-two bucket of frames, not once per length: 29 more lengths in
    the bucket of the first call compile nothing (before, the cut of the device result
    compiled a slice per length: 119 compilations and 4 of the 14 s of loading the paper-sized
    database's takes). The values match scipy's rotation vectors."""
    from jax import monitoring

    from jaxgait.internal import principal_expmaps

    compiles = []

    def listen(name, _secs, **_):
        if name == "/jax/core/compile/backend_compile_duration":
            compiles.append(name)

    monitoring.register_event_duration_secs_listener(listen)
    try:
        mats = Rotation.random(64 * 3, random_state=7).as_matrix().reshape(64, 3, 3, 3)
        principal_expmaps(mats[:35])  # the bucket of 64 frames compiles here
        compiles.clear()
        for n in range(36, 65):
            out = principal_expmaps(mats[:n])
            assert out.shape == (n, 3, 3)
        assert compiles == []
    finally:
        monitoring.unregister_event_duration_listener(listen)
    ref = Rotation.from_matrix(mats.reshape(-1, 3, 3)).as_rotvec().reshape(64, 3, 3)
    np.testing.assert_allclose(out, ref, atol=1e-9)
