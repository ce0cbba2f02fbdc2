"""A saturated continuous position controller for the quadrotor of eq. (50): thrust T and tilt rates w1, w2.

Conventions of eq. (50): inertial z down, ``v_dot = g e3 - (T / m) r3`` with ``r3 = R e3``; body rates
``R_dot = R S(w_b)``, so ``r3_dot = R (w_b x e3)`` and w3 does not move r3 (the yaw is left to section 6.2).

1. Acceleration command, per axis: ``a = a_d - kp sigma_p(p - p_d) - kd sigma_v(v - v_d)`` with
   ``sigma_b(x) = b tanh(x / b)``. For an exactly delivered a, each axis is ``e'' = -kp sigma_p(e) - kd sigma_v(e')``,
   globally asymptotically stable: ``V = kp int_0^e sigma_p + e'^2 / 2`` has ``V_dot = -kd e' sigma_v(e') <= 0``
   and LaSalle applies (V is radially unbounded since sigma_p grows to its bound).
2. Specific thrust vector ``F = g e3 - a`` (so that ``(T/m) r3 = F``), limited: ``F_z >= T_min / m`` and
   ``|F_h| <= tan(tilt_max) F_z``; then ``r3d = F / |F|`` and ``T = clip(m |F|, T_min, T_max)``. The commanded
   tilt ``acos(e3^T r3d)`` is at most tilt_max and T lies in [T_min, T_max] by construction.
3. Thrust-axis loop: with ``b = R^T r3d`` and ``c = R^T r3d_dot`` (feed-forward of the reference jerk only,
   ``r3d_dot = (I - r3d r3d^T) (-j_d) / |F|``), ``w12 = e3 x (k_tilt b + c)``, so ``r3_dot = R (c_perp +
   k_tilt b_perp)``; with c = 0, ``d(r3^T r3d)/dt = k_tilt (1 - (e3^T b)^2) >= 0``. |w12| is clipped to
   tilt_rate_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .batched import dot, norm, rmatvec


class ThrustCommand(NamedTuple):
    """Output of the position controller."""

    thrust: np.ndarray  #: T (...)
    w12: np.ndarray  #: [w1, w2, 0] (..., 3)
    r3d: np.ndarray  #: commanded thrust axis (..., 3)
    r3d_dot: np.ndarray  #: its feed-forward rate (reference jerk only) (..., 3)
    tilt: np.ndarray  #: commanded tilt acos(e3^T r3d) in rad (...)


@dataclass(frozen=True)
class PositionController:
    """Saturated position loop; defaults: kp = 2 1/s^2, kd = 2.5 1/s (per axis: wn = 1.41 rad/s, zeta = 0.88),
    b_p = 1 m, b_v = 1 m/s (|a - a_d| <= 4.5 m/s^2 per axis), tilt <= 35 deg, T in [0.3, 2] m g,
    k_tilt = 8 1/s, |w12| <= 4 rad/s. ``mass`` and ``gravity`` are the controller's model of the plant."""

    mass: float = 1.0
    gravity: float = 9.81
    kp: float = 2.0
    kd: float = 2.5
    bound_p: float = 1.0
    bound_v: float = 1.0
    tilt_max: float = np.radians(35.0)
    thrust_min_ratio: float = 0.3
    thrust_max_ratio: float = 2.0
    k_tilt: float = 8.0
    tilt_rate_max: float = 4.0

    def __post_init__(self) -> None:
        positive = ("mass", "gravity", "kp", "kd", "bound_p", "bound_v", "thrust_min_ratio", "k_tilt",
                    "tilt_rate_max")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.tilt_max < np.pi / 2:
            raise ValueError(f"tilt_max must be in (0, pi/2), got {self.tilt_max!r}")
        if not self.thrust_max_ratio > max(1.0, self.thrust_min_ratio):
            raise ValueError("thrust_max_ratio must exceed 1 (hover) and thrust_min_ratio")

    @property
    def thrust_bounds(self) -> tuple[float, float]:
        """``(T_min, T_max)`` in N."""
        mg = self.mass * self.gravity
        return self.thrust_min_ratio * mg, self.thrust_max_ratio * mg

    def __call__(self, p: np.ndarray, v: np.ndarray, R: np.ndarray, p_d: np.ndarray, v_d: np.ndarray,
                 a_d: np.ndarray, j_d: np.ndarray) -> ThrustCommand:
        """T and w12 for the state (p, v, R) and the reference position, velocity, acceleration and jerk."""
        t_min, t_max = self.thrust_bounds
        a = (a_d - (self.kp * self.bound_p) * np.tanh((p - p_d) / self.bound_p)
             - (self.kd * self.bound_v) * np.tanh((v - v_d) / self.bound_v))
        F = -a
        F[..., 2] = np.maximum(F[..., 2] + self.gravity, t_min / self.mass)
        h = np.sqrt(F[..., 0] ** 2 + F[..., 1] ** 2)
        scale = np.minimum(1.0, math.tan(self.tilt_max) * F[..., 2] / np.maximum(h, 1e-300))
        F[..., :2] *= scale[..., None]
        nF = norm(F)
        r3d = F / nF[..., None]
        thrust = np.clip(self.mass * nF, t_min, t_max)
        r3d_dot = (r3d * dot(r3d, j_d)[..., None] - j_d) / nF[..., None]
        b = rmatvec(R, self.k_tilt * r3d + r3d_dot)
        w12 = np.zeros_like(b)
        w12[..., 0], w12[..., 1] = -b[..., 1], b[..., 0]
        n = np.sqrt(w12[..., 0] ** 2 + w12[..., 1] ** 2)
        w12 *= np.minimum(1.0, self.tilt_rate_max / np.maximum(n, 1e-300))[..., None]
        return ThrustCommand(thrust, w12, r3d, r3d_dot, np.arccos(np.clip(r3d[..., 2], -1.0, 1.0)))
