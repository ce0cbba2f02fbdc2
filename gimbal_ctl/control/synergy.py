"""Potentials and the hysteretic jump rule of synergistic hybrid feedback (paper sections 3-4).

- ``V_q = |beta_q(x) - beta_q(e)|^2 / 2`` (eqs. 22, 34, 71), and ``W1(q, x) = V_q(x)`` on U_q, ``+inf``
  outside (eqs. 9, 23).
- ``W2(q, x, xi) = kx W1(q, x) + |xi|^2 / 2`` (eq. 15). The ``|xi|^2/2`` term is common to every chart, so
  ``mu2 = kx mu1`` (eq. 18): for Problem 2 the same delta acts on kx-scaled V.
- ``mu1(q, x) = W1(q, x) - min_p W1(p, x)`` (eq. 11). Flow set ``mu <= delta``, jump set ``mu >= delta``
  (eqs. 10, 17); an infinite W_q (x outside U_q) always lies in the jump set. The theory needs delta > 0;
  ``delta = 0`` is accepted only to show what hysteresis buys: it is the discontinuous switch "jump whenever
  another chart is strictly better" (``mu > 0``), which chatters under measurement noise.
- Jump map ``g(x) = argmin_q W(q, x)`` (eqs. 10, 16); ties go to the lowest chart index (deterministic).
"""

from __future__ import annotations

import numpy as np

from .batched import choose, dot, select


def potentials(beta: np.ndarray, in_domain: np.ndarray, beta_identity: np.ndarray) -> np.ndarray:
    """``W1(q, x)`` for every chart, shape (..., Q): V_q of eq. (22) on U_q, ``+inf`` outside (eq. 9)."""
    d = beta - beta_identity
    return np.where(in_domain, 0.5 * dot(d, d), np.inf)


def current(values: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The entry of chart q of a per-chart array (..., Q, ...) -> (..., ...)."""
    return select(values, q)


def hysteresis_gap(W: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``mu(q, x) = W(q, x) - min_p W(p, x)`` (eqs. 11, 18); ``+inf`` when x is outside U_q, nan when x is in
    no chart at all (possible only for a ``ChartSubset``)."""
    with np.errstate(invalid="ignore"):
        return current(W, q) - W.min(axis=-1)


def sets(W: np.ndarray, q: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """``((q, x) in C, (q, x) in D)``: C = ``mu <= delta``, D = ``mu >= delta`` (eqs. 10, 17); D = ``mu > 0``
    when delta = 0 (no hysteresis). A state in no chart is in neither."""
    mu = hysteresis_gap(W, q)
    return mu <= delta, (mu >= delta if delta > 0 else mu > 0)


def best_chart(W: np.ndarray) -> np.ndarray:
    """The jump map ``g(x) = argmin_q W(q, x)`` (eqs. 10, 16), lowest index on ties."""
    return W.argmin(axis=-1)


def jump_where(W: np.ndarray, q: np.ndarray, mask: np.ndarray, delta: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The jump map G of a closed loop applied where ``mask``: ``(q+, in C, in D)`` at the new chart."""
    q = np.where(mask, best_chart(W), q)
    return (q, *sets(W, q, delta))


def jump(W: np.ndarray, q: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Apply the jump rule: ``(q+, jumped)`` where ``q+ = g(x)`` on the jump set and ``q`` elsewhere.

    Written as ``W_q >= W_g + delta`` (the same set as ``mu >= delta``), which needs no inf - inf.
    """
    best = best_chart(W)
    W_q, W_best = current(W, q), current(W, best)
    jumped = W_q >= W_best + delta if delta > 0 else W_q > W_best
    return choose(jumped, best, q), jumped
