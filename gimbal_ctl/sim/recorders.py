"""Recorders for ``hybrid.solve``: a full trace for one run, and running summaries for Monte Carlo.

Definitions used in every summary:
- ``t_5deg`` / ``t_0.1deg``: the settling time, i.e. the end of the last step whose error exceeded 5 deg
  (0.1 deg); 0 if it never did; ``inf`` if the error still exceeds it at the end of the run.
- ``peak_input``: ``max |u|`` over the run (|xi| for Problem 1, |u| = |xi_dot| for Problem 2).
- ``jumps``: the number of jumps j at the end of the run.
"""

from __future__ import annotations

import numpy as np

THRESHOLDS_DEG = (5.0, 0.1)


class SummaryRecorder:
    """Running per-trajectory summary (O(batch) memory, so it suits 10^4 trajectories x 10^4 steps)."""

    def __init__(self, batch_shape: tuple[int, ...], dt: float) -> None:
        self.dt = dt
        self.last_above = {th: np.full(batch_shape, -np.inf) for th in THRESHOLDS_DEG}
        self.peak_input = np.zeros(batch_shape)
        self.final_error_deg = np.full(batch_shape, np.nan)
        self.t_end = 0.0

    def __call__(self, k: int, t: float, j: np.ndarray, out: dict[str, np.ndarray]) -> None:
        err = out["error_deg"]
        for th, last in self.last_above.items():
            np.copyto(last, t, where=err > th)
        np.maximum(self.peak_input, out["input_norm"], out=self.peak_input)
        self.final_error_deg = err
        self.t_end = t + self.dt

    def settling_time(self, threshold_deg: float) -> np.ndarray:
        """Settling time to ``threshold_deg`` (see the module docstring)."""
        last = self.last_above[threshold_deg]
        t = np.where(np.isfinite(last), last + self.dt, 0.0)
        return np.where(last >= self.t_end - self.dt - 1e-12, np.inf, t)


class TraceRecorder(SummaryRecorder):
    """Keeps every step's outputs (t, j, q, error_deg, input_norm, potential) of a single run."""

    def __init__(self, batch_shape: tuple[int, ...], dt: float) -> None:
        super().__init__(batch_shape, dt)
        self.rows: dict[str, list] = {"t": [], "j": [], "q": [], "error_deg": [], "input_norm": [], "potential": []}

    def __call__(self, k: int, t: float, j: np.ndarray, out: dict[str, np.ndarray]) -> None:
        super().__call__(k, t, j, out)
        self.rows["t"].append(t)
        self.rows["j"].append(np.array(j))
        for key in ("q", "error_deg", "input_norm", "potential"):
            self.rows[key].append(np.array(out[key]))

    def arrays(self) -> dict[str, np.ndarray]:
        return {key: np.asarray(value) for key, value in self.rows.items()}
