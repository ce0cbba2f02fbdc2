"""Run one closed-loop simulation (or a batch of them) and summarise it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gimbal_ctl.control.controller import HybridController

from .closed_loop import GROUPS, ClosedLoop
from .hybrid import HybridArc, SolverConfig, solve
from .recorders import SummaryRecorder, TraceRecorder


@dataclass
class BatchResult:
    """Per-trajectory outcomes of a batch."""

    final_error_deg: np.ndarray
    t_5deg: np.ndarray
    t_01deg: np.ndarray
    peak_input: np.ndarray
    jumps: np.ndarray
    termination: np.ndarray
    final_position_error: np.ndarray | None = None  #: |pe| at the end (SE(3) runs); None for rotation groups

    @staticmethod
    def from_run(rec: SummaryRecorder, arc: HybridArc) -> BatchResult:
        return BatchResult(rec.final_error_deg, rec.settling_time(5.0), rec.settling_time(0.1), rec.peak_input,
                           arc.j, arc.termination)

    @staticmethod
    def concatenate(parts: list[BatchResult]) -> BatchResult:
        def cat(name: str) -> np.ndarray | None:
            values = [getattr(p, name) for p in parts]
            return None if any(v is None for v in values) else np.concatenate(values)

        return BatchResult(*(cat(f) for f in BatchResult.__dataclass_fields__))


def simulate_batch(controller: HybridController, group: str, x0: np.ndarray, config: SolverConfig,
                   xi0: np.ndarray | None = None, noise: Any = None, seed: int = 0,
                   trace: bool = False) -> tuple[BatchResult, HybridArc, SummaryRecorder]:
    """Simulate the closed loop from every x0 in the batch (q(0) = 0, xi(0) = xi0 or 0)."""
    loop = ClosedLoop(controller, GROUPS[group], noise=noise, seed=seed)
    s0 = loop.initial_state(x0, None, xi0)
    batch = np.shape(s0.q)
    rec = (TraceRecorder if trace else SummaryRecorder)(batch, config.dt)
    arc = solve(loop, s0, config, record=rec, batch_shape=batch)
    return BatchResult.from_run(rec, arc), arc, rec


def summary(result: BatchResult, index: int = 0) -> dict[str, float | int | str]:
    """The summary of one trajectory: final error, jumps, times to 5 and 0.1 deg, peak |input|."""
    return {
        "final_error_deg": float(result.final_error_deg[index]),
        "jumps": int(result.jumps[index]),
        "time_to_5deg_s": float(result.t_5deg[index]),
        "time_to_0.1deg_s": float(result.t_01deg[index]),
        "peak_input": float(result.peak_input[index]),
        "termination": str(result.termination[index]) or "end of TSPAN",
    }
