"""The synergistic hybrid controller: logic variable q, jump rule with hysteresis, and a feedback law.

One object serves every group and every batch size: ``x`` is a group element with any leading batch
dimensions (``(..., 3, 3)`` SO(3), ``(..., 2, 2)`` SO(2), ``(..., 4, 4)`` SE(3)), ``q`` an integer array of the
batch shape. The controller is pure: ``step`` returns the new chart and the input and changes nothing.

Order within one step (jump priority, as in HyEQ's default rule): evaluate every chart, jump to
``argmin_p W(p, x)`` if ``mu(q, x) >= delta``, then evaluate the law in the (possibly new) chart. One jump
per step suffices, since after it ``mu = 0 < delta``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from . import laws, synergy
from .atlas import Atlas

Law = Literal["gradient", "second-order", "saturated"]
LAWS: tuple[str, ...] = ("gradient", "second-order", "saturated")


class Step(NamedTuple):
    """Result of one controller step."""

    q: np.ndarray  #: chart after the jump rule
    u: np.ndarray  #: the input: xi (Problem 1) or the acceleration u (Problem 2, second-order law)
    jumped: np.ndarray  #: whether the jump rule fired
    potential: np.ndarray  #: V_q(x) in the chart used


@dataclass(frozen=True)
class HybridController:
    """Hybrid feedback (10)/(16) with law (12), (19) or (25) on ``atlas``.

    ``delta`` is compared with ``mu1`` (first-order laws) or with ``mu2 = kx mu1`` (second-order law). It must be
    > 0 for the paper's guarantees; 0 gives the non-hysteretic switch (see ``synergy``), for comparison only.
    """

    atlas: Atlas
    law: Law = "saturated"
    kx: float = 1.0
    delta: float = 1.0
    kxi: float = 1.0
    saturation: laws.TanhSaturation = field(default_factory=laws.TanhSaturation)

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ValueError(f"unknown law {self.law!r}: expected one of {LAWS}")
        for name in ("kx", "kxi"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (np.isfinite(self.delta) and self.delta >= 0):
            raise ValueError(f"delta must be a finite number >= 0, got {self.delta!r}")

    @property
    def needs_velocity(self) -> bool:
        """True for the second-order law, which takes the velocity xi and returns an acceleration."""
        return self.law == "second-order"

    def potentials(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W, beta)``: ``W(q, x)`` of every chart, scaled by kx for the second-order law (eq. 15),
        and beta_q(x) of every chart."""
        beta, valid = self.atlas.coordinates(x)
        W = synergy.potentials(beta, valid, self.atlas.beta_identity)
        return (self.kx * W if self.needs_velocity else W), beta

    def feedback(self, x: np.ndarray, q: np.ndarray, beta: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        """The law's input in chart q, given ``beta`` of every chart at x (from ``potentials``)."""
        b = synergy.current(beta, q)
        err = b - self.atlas.beta_identity[q]
        if self.law == "saturated":
            return laws.saturated_law(self.atlas.jacobian_inverse(x, q, b), err, self.kx, self.saturation)
        if self.law == "gradient":
            return laws.gradient_law(self.atlas.jacobian(x, q, b), err, self.kx)
        if xi is None:
            raise ValueError("the second-order law needs the velocity xi")
        return laws.second_order_law(self.atlas.jacobian(x, q, b), err, xi, self.kx, self.kxi)

    def step(self, x: np.ndarray, q: np.ndarray, xi: np.ndarray | None = None) -> Step:
        """Apply the jump rule at (q, x), then return the input of the chosen law."""
        W, beta = self.potentials(x)
        q_new, jumped = synergy.jump(W, np.asarray(q, dtype=np.intp), self.delta)
        u = self.feedback(x, q_new, beta, xi)
        V = synergy.current(W, q_new)
        return Step(q_new, u, jumped, V / self.kx if self.needs_velocity else V)

    def initial_chart(self, x: np.ndarray) -> np.ndarray:
        """The best chart at x, ``argmin_q W(q, x)`` (a natural q(0))."""
        return synergy.best_chart(self.potentials(x)[0])
