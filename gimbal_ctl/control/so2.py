"""The rotation group SO(2) (paper section 6): R2(alpha), S2D of eq. (44), Pi of eq. (45).

Convention: ``R2(alpha) = [[cos a, -sin a], [sin a, cos a]]`` (eq. 46) and ``Rz_dot = Rz S2D(w)`` (eq. 43),
so ``alpha_dot = w``. Leading batch dimensions are accepted everywhere.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.eye(2)


def hat(w: np.ndarray | float) -> np.ndarray:
    """S2D(w) of eq. (44): ``[[0, -w], [w, 0]]``; ``w`` has shape (...,) or (..., 1)."""
    w = np.asarray(w, dtype=float)
    if w.ndim and w.shape[-1] == 1:
        w = w[..., 0]
    out = np.zeros(w.shape + (2, 2))
    out[..., 0, 1] = -w
    out[..., 1, 0] = w
    return out


def vee(M: np.ndarray) -> np.ndarray:
    """S2D^-1: the scalar of the skew part of M, ``(M21 - M12) / 2``, shape (...,)."""
    M = np.asarray(M, dtype=float)
    return 0.5 * (M[..., 1, 0] - M[..., 0, 1])


def rotation(alpha: np.ndarray | float) -> np.ndarray:
    """R2(alpha) of eq. (46)."""
    a = np.asarray(alpha, dtype=float)
    c, s = np.cos(a), np.sin(a)
    return np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)


def exp(w: np.ndarray | float) -> np.ndarray:
    """``expm(S2D(w)) = R2(w)``; ``w`` has shape (...,) or (..., 1)."""
    w = np.asarray(w, dtype=float)
    if w.ndim and w.shape[-1] == 1:
        w = w[..., 0]
    return rotation(w)


def angle(R: np.ndarray) -> np.ndarray:
    """The angle of R in (-pi, pi], ``atan2(R21, R11)``: the logarithm, ``exp(angle(R)) = R``."""
    R = np.asarray(R, dtype=float)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


log = angle


def tangent_map(R: np.ndarray) -> np.ndarray:
    """Pi(x) of eq. (45), shape (..., 4, 1): ``vec(R S2D(w)) = Pi(x) w`` with ``x = vec(R)``.

    ``Pi = [R12, R22, -R11, -R21]^T``.
    """
    R = np.asarray(R, dtype=float)
    return np.stack((R[..., 0, 1], R[..., 1, 1], -R[..., 0, 0], -R[..., 1, 0]), -1)[..., None]
