"""Emulated quadrotor, eq. (50): position p and velocity v (inertial), attitude R; inputs thrust T, body rate w_b.

``p_dot = v``, ``v_dot = g e3 - (T / m) R e3``, ``R_dot = R S(w_b)``. The inertial z axis points down (gravity
``+g e3``), so hover is ``R = I``, ``T = m g``. Aerodynamic forces are neglected, as in the paper.

Integration over a step dt with the inputs held (zero-order hold): ``R+ = R exp(dt S(w_b))`` (exact) and, with
the acceleration at the start of the step, ``v+ = v + dt a``, ``p+ = p + dt v + dt^2 a / 2`` (first order in
the attitude change within the step). Batched over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gimbal_ctl.control import so3


class QuadrotorState(NamedTuple):
    """Plant state: p (..., 3), v (..., 3), R (..., 3, 3)."""

    p: np.ndarray
    v: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class Quadrotor:
    """The rigid quadrotor of eq. (50) with mass ``mass`` [kg] and gravity ``gravity`` [m/s^2]."""

    mass: float = 1.0
    gravity: float = 9.81

    def __post_init__(self) -> None:
        if not (self.mass > 0 and self.gravity >= 0):
            raise ValueError(f"need mass > 0 and gravity >= 0, got mass={self.mass}, gravity={self.gravity}")

    def acceleration(self, R: np.ndarray, thrust: np.ndarray) -> np.ndarray:
        """``v_dot = g e3 - (T / m) R e3``."""
        a = -(np.asarray(thrust, dtype=float) / self.mass)[..., None] * R[..., :, 2]
        a[..., 2] += self.gravity
        return a

    def step(self, s: QuadrotorState, thrust: np.ndarray, w_b: np.ndarray, dt: float) -> QuadrotorState:
        """Advance by dt with T and w_b held."""
        a = self.acceleration(s.R, thrust)
        return QuadrotorState(s.p + dt * s.v + 0.5 * dt * dt * a, s.v + dt * a, s.R @ so3.exp(dt * np.asarray(w_b)))
