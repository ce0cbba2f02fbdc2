"""Feedback laws of the paper, written in chart coordinates with ``err = beta_q(x) - beta_q(e)``.

``Pi(x)^T grad V_q(x) = A_q^T err`` (the reading of eq. 12 verified in the notes, independent of how beta_q is
extended off the group), so:
- gradient law (12):     ``kappa1 = -kx A_q^T err``
- second-order law (19): ``kappa2 = -kx A_q^T err - kxi xi``   (the input is the acceleration u of eq. 4)
- saturated law (25):    ``kappa_b = -kx A_q^-1 sigma_b(err)``, ``sigma_b`` componentwise (eq. 24), so that
  ``d beta_q / dt = -kx sigma_b(err)`` exactly and ``|kappa_b| <= kx ||A_q^-1|| sqrt(n) b``.

Saturations meet Definition 2: ``l_b`` is C^1, ``l_b(0) = 0``, ``l_b(x) x > 0`` for ``x != 0``, and
``|l_b| <= b``. Any callable with a ``bound`` attribute and those properties can be passed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batched import matvec, rmatvec


@dataclass(frozen=True)
class TanhSaturation:
    """``l_b(x) = b tanh(x / b)`` (the default; unit slope at 0)."""

    bound: float = 1.0

    def __post_init__(self) -> None:
        if not self.bound > 0:
            raise ValueError(f"saturation bound must be > 0, got {self.bound!r}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.bound * np.tanh(np.asarray(x) / self.bound)


@dataclass(frozen=True)
class AlgebraicSaturation:
    """``l_b(x) = x / sqrt(1 + (x / b)^2)`` (unit slope at 0, slower approach to the bound than tanh)."""

    bound: float = 1.0

    def __post_init__(self) -> None:
        if not self.bound > 0:
            raise ValueError(f"saturation bound must be > 0, got {self.bound!r}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        return x / np.sqrt(1.0 + (x / self.bound) ** 2)


def gradient_law(A: np.ndarray, err: np.ndarray, kx: float) -> np.ndarray:
    """kappa1 of eq. (12): ``-kx A^T err``."""
    return -kx * rmatvec(A, err)


def second_order_law(A: np.ndarray, err: np.ndarray, xi: np.ndarray, kx: float, kxi: float) -> np.ndarray:
    """kappa2 of eq. (19): ``-kx A^T err - kxi xi``."""
    return gradient_law(A, err, kx) - kxi * np.asarray(xi)


def saturated_law(A_inv: np.ndarray, err: np.ndarray, kx: float, saturation: TanhSaturation) -> np.ndarray:
    """kappa_b of eq. (25): ``-kx A^-1 sigma_b(err)``."""
    return -kx * matvec(A_inv, saturation(err))
