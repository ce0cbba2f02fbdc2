"""Closed loops of the hybrid controller with the kinematic plants of the paper, as ``HybridSystem``s.

Problem 1 (eq. 1): ``x_dot = Pi(x) xi`` with ``xi = kappa(q, x)``; Problem 2 (eq. 4): ``x_dot = Pi(x) xi``,
``xi_dot = kappa2(q, x, xi)``. The group element x is ``(..., k, k)``: Re of eq. (32) on SO(3), Rz on SO(2),
Me on SE(3). Flow: Lie-Euler, ``x+ = x exp(dt xi)`` and ``xi+ = xi + dt u`` (first order; exact for a
zero-order-hold controller of period dt in Problem 1). Jumps: ``q+ = argmin_p W(p, x)`` where mu >= delta.

Measurement noise (robustness of hysteresis, claim 6): ``noise(rng, shape)`` returns a tangent perturbation
eta; the controller then sees ``x exp(eta)`` while the plant integrates the true x.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from gimbal_ctl.control import se3, so2, so3, synergy
from gimbal_ctl.control.batched import norm
from gimbal_ctl.control.controller import HybridController

from .hybrid import HybridSystem


class Group(NamedTuple):
    """What the simulator needs of a matrix Lie group."""

    name: str
    dim: int
    exp: Callable[[np.ndarray], np.ndarray]
    error_deg: Callable[[np.ndarray], np.ndarray]  #: attitude error of x in degrees


def _so2_error_deg(x: np.ndarray) -> np.ndarray:
    return np.degrees(np.abs(so2.angle(x)))


GROUPS = {
    "so3": Group("so3", 3, so3.exp, lambda x: np.degrees(so3.angle(x))),
    "so2": Group("so2", 1, so2.exp, _so2_error_deg),
    "se3": Group("se3", 6, se3.exp, lambda x: np.degrees(so3.angle(x[..., :3, :3]))),
}


class LoopState(NamedTuple):
    """The closed-loop state: group element x, chart q and (Problem 2) velocity xi."""

    x: np.ndarray
    q: np.ndarray
    xi: np.ndarray | None = None


@dataclass
class _Cache:
    measured: np.ndarray
    W: np.ndarray
    beta: np.ndarray


class ChartSwitching(HybridSystem):
    """The jump map G shared by the closed loops: only the chart q jumps, to ``argmin_p W(p, x)`` (eqs. 10, 16).

    Subclasses hold ``controller`` and a NamedTuple state with a field ``q``, and cache ``W`` in ``sets``.
    """

    controller: HybridController

    def jump(self, t: float, s: Any, mask: np.ndarray, cache: Any) -> tuple[Any, np.ndarray, np.ndarray, Any]:
        q, in_C, in_D = synergy.jump_where(cache.W, s.q, mask, self.controller.delta)
        return s._replace(q=q), in_C, in_D, cache


class ClosedLoop(ChartSwitching):
    """The hybrid closed loop (13), (20) or (26) for ``controller`` on ``group``."""

    def __init__(self, controller: HybridController, group: Group,
                 noise: Callable[[np.random.Generator, tuple[int, ...]], np.ndarray] | None = None,
                 seed: int = 0) -> None:
        self.controller = controller
        self.group = group
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def initial_state(self, x0: np.ndarray, q0: np.ndarray | int | None = None,
                      xi0: np.ndarray | None = None) -> LoopState:
        """State at t = 0; ``q0 = None`` starts in chart 0 (the jump rule then picks the best chart)."""
        x0 = np.asarray(x0, dtype=float)
        batch = x0.shape[:-2]
        q = np.zeros(batch, dtype=np.intp) if q0 is None else np.broadcast_to(np.asarray(q0, np.intp), batch).copy()
        if self.controller.needs_velocity:
            xi0 = np.zeros(batch + (self.group.dim,)) if xi0 is None else np.asarray(xi0, dtype=float)
        return LoopState(x0, q, xi0)

    def _measure(self, x: np.ndarray) -> np.ndarray:
        if self.noise is None:
            return x
        return x @ self.group.exp(self.noise(self.rng, x.shape[:-2]))

    def sets(self, t: float, s: LoopState) -> tuple[np.ndarray, np.ndarray, _Cache]:
        measured = self._measure(s.x)
        W, beta = self.controller.potentials(measured)
        return (*synergy.sets(W, s.q, self.controller.delta), _Cache(measured, W, beta))

    def flow(self, t: float, s: LoopState, dt: float, cache: _Cache):
        u = self.controller.feedback(cache.measured, s.q, cache.beta, s.xi)
        V = synergy.current(cache.W, s.q)
        outputs = {"q": s.q, "input_norm": norm(u), "error_deg": self.group.error_deg(s.x),
                   "potential": V}
        if s.xi is None:
            return s._replace(x=s.x @ self.group.exp(dt * u)), outputs
        return s._replace(x=s.x @ self.group.exp(dt * s.xi), xi=s.xi + dt * u), outputs

    def is_finite(self, s: LoopState) -> np.ndarray:
        ok = np.isfinite(s.x).all(axis=(-2, -1))
        return ok if s.xi is None else ok & np.isfinite(s.xi).all(axis=-1)
