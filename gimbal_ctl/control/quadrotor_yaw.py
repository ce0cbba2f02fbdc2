"""The yaw of a quadrotor about its thrust axis as a system on SO(2), paper section 6.2, eqs. (51)-(66).

Conventions (eq. 50 and notes section 0): ``R`` rotates body vectors to the inertial frame, ``R_dot = R S(w_b)``
with the body rate ``w_b = [w1, w2, w3]``; ``r3 = R e3`` is the thrust axis. ``rd`` is a unit heading reference
(``e3^T rd = 0`` in the paper; any ``rd`` not parallel to ``r3`` works here) and ``rd_dot`` its time derivative.

- (51) ``r1d = -S(r3)^2 rd / |S(r3) rd|``: rd projected on the plane orthogonal to r3, normalised.
- (52) ``e1d = R^T r1d``; (58)-(60) ``Rz = [[cz, -sz], [sz, cz]]``, ``cz = e1^T e1d``, ``sz = -e2^T e1d``.
  Erratum E7: ``Rz = R2(alpha)`` with alpha the angle from e1d to e1 about e3 (``alpha = psi - psi_d`` when level).
- (63) ``Rz_dot = Rz S2D(w_bar)`` with, erratum E3 (the printed fraction of (65)-(66) has the wrong sign),
  ``w_bar = w3 + c``, ``c = [rd^T S(r3) rd_dot - (rd^T R w12)(rd^T r3)] / |S(r3) rd|^2``, ``w12 = [w1, w2, 0]``,
  so the yaw rate that realises a commanded w_bar is ``w3 = w_bar - c`` (eq. 66, corrected).
  This equals the definition (64) and the corrected (57) (erratum E2); derivation: ``a = R^T rd`` gives
  ``e1d = P a / |P a|`` with ``P = I - e3 e3^T``, ``e1d_dot = S(e1d) e3 w_bar`` (56) with
  ``w_bar = e1d^T S(e3) a_dot / |P a|`` and ``a_dot = R^T rd_dot - S(w_b) a``; expanding with ``|a| = 1`` gives c.

All forms are singular when rd is parallel to r3; they raise ValueError there. Leading batch dimensions are
accepted everywhere (vectors ``(..., 3)``, rotations ``(..., 3, 3)``).
"""

from __future__ import annotations

import numpy as np

from .batched import cross, dot, matvec, rmatvec

#: smallest |S(r3) rd| accepted (rd within 0.06 deg of the thrust axis is refused)
MIN_TRANSVERSE = 1e-3


def _thrust_axis(R: np.ndarray) -> np.ndarray:
    return np.asarray(R, dtype=float)[..., :, 2]


def _transverse(r3: np.ndarray, rd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``S(r3) rd`` and its norm, refusing rd parallel to the thrust axis."""
    s = cross(r3, rd)
    n = np.linalg.norm(s, axis=-1)
    if np.any(~(n >= MIN_TRANSVERSE)):
        raise ValueError(f"heading reference rd is (nearly) parallel to the thrust axis r3: |S(r3) rd| = "
                         f"{np.min(n):.3g} < {MIN_TRANSVERSE}; the yaw about r3 is undefined there")
    return s, n


def heading_reference(R: np.ndarray, rd: np.ndarray) -> np.ndarray:
    """``r1d = -S(r3)^2 rd / |S(r3) rd|`` of eq. (51), in the inertial frame."""
    r3 = _thrust_axis(R)
    s, n = _transverse(r3, rd)
    return -cross(r3, s) / n[..., None]


def yaw_error(R: np.ndarray, rd: np.ndarray) -> np.ndarray:
    """``Rz`` of eqs. (58)-(60) from ``e1d = R^T r1d`` (52), shape (..., 2, 2); ``Rz = R2(alpha)`` (E7)."""
    e1d = rmatvec(R, heading_reference(R, rd))
    cz, sz = e1d[..., 0], -e1d[..., 1]
    return np.stack((np.stack((cz, -sz), -1), np.stack((sz, cz), -1)), -2)


def _drift(R: np.ndarray, w12: np.ndarray, rd: np.ndarray, rd_dot: np.ndarray) -> np.ndarray:
    """``c = [rd^T S(r3) rd_dot - (rd^T R w12)(rd^T r3)] / |S(r3) rd|^2`` (the part of w_bar not due to w3)."""
    r3 = _thrust_axis(R)
    _, n = _transverse(r3, rd)
    w12 = np.asarray(w12, dtype=float)
    w12 = np.concatenate((w12[..., :2], np.zeros(w12.shape[:-1] + (1,))), axis=-1)
    Rw12 = matvec(R, w12)
    return (dot(rd, cross(r3, rd_dot)) - dot(rd, Rw12) * dot(rd, r3)) / n**2


def yaw_rate_bar(R: np.ndarray, w_b: np.ndarray, rd: np.ndarray, rd_dot: np.ndarray) -> np.ndarray:
    """``w_bar`` of eq. (65), corrected (erratum E3): ``w3 + c``; shape (...)."""
    w_b = np.asarray(w_b, dtype=float)
    return w_b[..., 2] + _drift(R, w_b, rd, rd_dot)


def yaw_rate(R: np.ndarray, w12: np.ndarray, rd: np.ndarray, rd_dot: np.ndarray, w_bar: np.ndarray) -> np.ndarray:
    """``w3`` of eq. (66), corrected (erratum E3): ``w_bar - c``; ``w12`` is ``(..., 2)`` or ``(..., 3)``
    (a third entry is ignored). Shape (...)."""
    return np.asarray(w_bar, dtype=float) - _drift(R, w12, rd, rd_dot)
