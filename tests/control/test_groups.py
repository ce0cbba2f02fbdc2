"""Group operations: exp/log inverse pairs, quaternions against scipy, exactness at angle pi."""

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from gimbal_ctl.control import se3, so2, so3


def test_quaternion_matches_scipy_including_angle_pi():
    rng = np.random.default_rng(0)
    R = np.concatenate((so3.random_uniform(rng, 500), so3.half_turn(rng.normal(size=(200, 3))),
                        so3.half_turn(np.eye(3))))
    p = so3.quat_from_matrix(R)
    ref = Rotation.from_matrix(R).as_quat(scalar_first=True)
    assert np.abs(np.abs(np.sum(p * ref, axis=1)) - 1).max() < 1e-12
    np.testing.assert_allclose(so3.matrix_from_quat(p), R, atol=1e-14)
    a = so3.random_uniform(rng, 50)
    b = so3.random_uniform(rng, 50)
    prod = so3.quat_multiply(so3.quat_from_matrix(a), so3.quat_from_matrix(b))
    np.testing.assert_allclose(so3.matrix_from_quat(prod), a @ b, atol=1e-14)


def test_exp_log_are_inverse_and_match_expm():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(300, 3))
    w *= (rng.uniform(0, np.pi, 300) / np.linalg.norm(w, axis=1))[:, None]
    w = np.vstack((w, [[1e-9, 0, 0], [0, 0, 0]]))
    R = so3.exp(w)
    np.testing.assert_allclose(R, np.array([expm(so3.hat(v)) for v in w]), atol=1e-13)
    np.testing.assert_allclose(so3.log(R), w, atol=1e-10)
    np.testing.assert_allclose(so3.angle(R), np.linalg.norm(w, axis=1), atol=1e-10)


def test_angle_is_exact_near_pi():
    axis = np.array([1.0, 2.0, -0.5])
    for eps in (0.0, 1e-9, 1e-6):
        assert abs(so3.angle(so3.rotation(axis, np.pi - eps)) - (np.pi - eps)) < 1e-12
    assert so3.angle(so3.half_turn(axis)) == np.pi


def test_hat_vee():
    rng = np.random.default_rng(2)
    v, w = rng.normal(size=(2, 10, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", so3.hat(v), w), np.cross(v, w), atol=1e-15)
    np.testing.assert_allclose(so3.vee(so3.hat(v)), v)


def test_so2_exp_log_hat_vee():
    a = np.linspace(-3, 3, 7)
    np.testing.assert_allclose(so2.exp(a), np.array([expm(so2.hat(x)) for x in a]), atol=1e-14)
    np.testing.assert_allclose(so2.log(so2.exp(a)), a, atol=1e-14)
    np.testing.assert_allclose(so2.vee(so2.hat(a)), a)


def test_se3_exp_log_hat_vee():
    rng = np.random.default_rng(3)
    xi = rng.normal(size=(20, 6))
    xi[:, :3] *= (rng.uniform(0, 3.0, 20) / np.linalg.norm(xi[:, :3], axis=1))[:, None]
    xi[0, :3] = 1e-9
    np.testing.assert_allclose(se3.vee(se3.hat(xi)), xi)
    M = se3.exp(xi)
    np.testing.assert_allclose(M, np.array([expm(t) for t in se3.hat(xi)]), atol=1e-12)
    np.testing.assert_allclose(se3.log(M), xi, atol=1e-10)
    np.testing.assert_allclose(se3.inverse(M) @ M, np.broadcast_to(np.eye(4), M.shape), atol=1e-13)
