"""The special Euclidean group SE(3) (paper section 7) as 4x4 homogeneous matrices.

Convention: ``M = [[R, p], [0, 1]]`` and ``M_dot = M [[S(w), v], [0, 0]]`` (eq. 68): ``w`` and ``v`` are
body-frame angular and linear velocities, so ``p_dot = R v``. Leading batch dimensions are accepted.
"""

from __future__ import annotations

import numpy as np

from . import so3

IDENTITY = np.eye(4)


def compose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The homogeneous matrix of (R, p)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    M = np.zeros(shape + (4, 4))
    M[..., :3, :3] = R
    M[..., :3, 3] = p
    M[..., 3, 3] = 1.0
    return M


def rotation_part(M: np.ndarray) -> np.ndarray:
    """R of M."""
    return M[..., :3, :3]


def translation_part(M: np.ndarray) -> np.ndarray:
    """p of M."""
    return M[..., :3, 3]


def inverse(M: np.ndarray) -> np.ndarray:
    """``M^-1 = [[R^T, -R^T p], [0, 1]]`` (eq. 78)."""
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    return compose(Rt, -np.einsum("...ij,...j->...i", Rt, M[..., :3, 3]))


def exp(xi: np.ndarray) -> np.ndarray:
    """``expm([[S(w), v], [0, 0]])`` for the twist ``xi = [w, v]`` (shape (..., 6)), in closed form.

    The translation is ``J(w) v`` with ``J = I + (1 - cos t)/t^2 S(w) + (t - sin t)/t^3 S(w)^2``.
    """
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    th2 = np.einsum("...i,...i->...", w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (safe - np.sin(safe)) / safe**3)
    K = so3.hat(w)
    K2 = K @ K
    J = so3.IDENTITY + b[..., None, None] * K + c[..., None, None] * K2
    return compose(so3.exp(w), np.einsum("...ij,...j->...i", J, v))


def tangent_map(M: np.ndarray) -> np.ndarray:
    """Pi(x) of eq. (70), shape (..., 12, 6), for ``x = [vec(R); p]`` and ``xi = [w; v]``."""
    R = M[..., :3, :3]
    out = np.zeros(M.shape[:-2] + (12, 6))
    out[..., :9, :3] = so3.tangent_map(R)
    out[..., 9:, 3:] = R
    return out
