"""Recommended gains per group, law and atlas (notes section 7), in one place for the simulator and daemon.

- Saturated law: ``kx = 1``, ``b = 1`` (local rate kx in every chart; |w| <= 1.61 Cayley, 2.39 log).
- Gradient law: kx normalised to a unit chart-0 rate: 4 (Cayley), pi^2 (log); SO(2): (3 pi^2 / 4)^2.
- Second-order law: ``kx = 1``, ``kxi = 1``.
- delta = 1 on SO(3) and SE(3) (about 10% of nu_max), 0.01 on SO(2) (about 11% of nu_max = 0.090).
"""

from __future__ import annotations

import math

GROUPS = ("so3", "so2", "se3")


def recommended_gains(group: str, law: str, atlas: str = "cayley") -> dict[str, float]:
    """``{"kx", "kxi", "delta", "bound"}`` recommended for ``group`` ("so3", "so2", "se3"), law and atlas."""
    if group not in GROUPS:
        raise ValueError(f"unknown group {group!r}: expected one of {GROUPS}")
    delta = 0.01 if group == "so2" else 1.0
    kx = 1.0
    if law == "gradient":
        kx = (0.75 * math.pi**2) ** 2 if group == "so2" else (4.0 if atlas == "cayley" else math.pi**2)
    return {"kx": kx, "kxi": 1.0, "delta": delta, "bound": 1.0}
