"""Recommended gains per group, law and atlas (notes section 7), in one place for the simulator and daemon.

- Saturated law: ``kx = 1``, ``b = 1`` (local rate kx in every chart; |w| <= 1.61 Cayley, 2.39 log).
- Gradient law: kx normalised to a unit chart-0 rate: 4 (Cayley), pi^2 (log); SO(2): (3 pi^2 / 4)^2.
- Second-order law: kx normalised as for the gradient law (unit chart-0 stiffness), ``kxi = 2`` (critical
  damping in chart 0). The notes' ``kx = kxi = 1`` leaves log chart 0 with stiffness 1/pi^2: 332 of 1000
  starts were still above 0.1 deg after 40 s, against none after 10 s with these gains.
- delta = 1 on SO(3) and SE(3) (about 10% of nu_max), 0.01 on SO(2) (about 11% of nu_max = 0.090).
"""

from __future__ import annotations

import math

GROUPS = ("so3", "so2", "se3")
# eigenvalue of A_e^T A_e in chart 0 (notes section 5): the local stiffness per unit kx
_CHART0_STIFFNESS = {"cayley": 0.25, "log": 1.0 / math.pi**2, "so2": (4.0 / (3.0 * math.pi**2)) ** 2}


def recommended_gains(group: str, law: str, atlas: str = "cayley") -> dict[str, float]:
    """``{"kx", "kxi", "delta", "bound"}`` recommended for ``group`` ("so3", "so2", "se3"), law and atlas."""
    if group not in GROUPS:
        raise ValueError(f"unknown group {group!r}: expected one of {GROUPS}")
    delta = 0.01 if group == "so2" else 1.0
    kx, kxi = 1.0, 1.0
    if law in ("gradient", "second-order"):
        kx = (0.75 * math.pi**2) ** 2 if group == "so2" else (4.0 if atlas == "cayley" else math.pi**2)
    if law == "second-order":
        kxi = 2.0 * math.sqrt(kx * _CHART0_STIFFNESS.get(group if group == "so2" else atlas, 1.0))
    return {"kx": kx, "kxi": kxi, "delta": delta, "bound": 1.0}
