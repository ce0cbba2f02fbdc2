"""Small batched linear-algebra helpers (leading batch dimensions), shared by the whole core.

They are written to be cheap at batch size 1 (the daemon) as well as at 10^4 (Monte Carlo).
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a . b`` over the last axis."""
    return (a * b).sum(axis=-1)


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``A v`` for A (..., m, n), v (..., n)."""
    return (A @ v[..., None])[..., 0]


def rmatvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``A^T v`` for A (..., m, n), v (..., m)."""
    return (v[..., None, :] @ A)[..., 0, :]
