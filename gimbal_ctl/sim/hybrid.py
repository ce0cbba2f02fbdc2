"""A hybrid-equations solver with the semantics of the HyEQ toolbox, batched over trajectories.

A hybrid system H = (C, F, D, G) (Goebel, Sanfelice, Teel) is given as a ``HybridSystem``:

- ``sets(t, x)`` returns the flow-set and jump-set masks ``x in C``, ``x in D`` and a cache of whatever the
  maps can reuse at x (the controller's chart coordinates, say);
- ``jump(t, x, mask, cache)`` applies the jump map G where ``mask`` holds and returns the new state with its
  sets and cache;
- ``flow(t, x, dt, cache)`` integrates the flow map F over [t, t + dt] and returns the new state and the
  outputs (per-trajectory arrays) that held during the step.

Priority rule when ``x in C and x in D``: ``"jump"`` (HyEQ rule 1, the default) jumps, ``"flow"`` (rule 2) flows.
A state in neither set terminates its trajectory ("left C u D"). Zeno guard: a trajectory with more than
``max_jumps_per_window`` jumps inside one window of ``zeno_window`` seconds, or more than
``max_consecutive_jumps`` at one instant, is terminated ("zeno"). Non-finite states terminate ("not finite").

The solution is a hybrid arc: times t_k = k dt, the jump counter j_k of each trajectory after the jumps at t_k,
and the recorded outputs. For a single trajectory the arc also lists its jumps as (t, j) rows, as HyEQ does.
Flow integration is the system's business; the closed loops of this package use the Lie-Euler method (first
order), i.e. ``X+ = X exp(dt xi)`` with xi held over the step: exact for a zero-order-hold digital controller
at rate 1/dt, and first-order accurate for the continuous-time closed loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Priority = Literal["jump", "flow"]


class HybridSystem(ABC):
    """H = (C, F, D, G) acting on a batched state (any object; the system knows its layout)."""

    @abstractmethod
    def sets(self, t: float, x: Any) -> tuple[np.ndarray, np.ndarray, Any]:
        """``(in_C, in_D, cache)`` at state x (masks of the batch shape)."""

    @abstractmethod
    def jump(self, t: float, x: Any, mask: np.ndarray, cache: Any) -> tuple[Any, np.ndarray, np.ndarray, Any]:
        """Apply G where ``mask``: ``(x+, in_C(x+), in_D(x+), cache(x+))``."""

    @abstractmethod
    def flow(self, t: float, x: Any, dt: float, cache: Any) -> tuple[Any, dict[str, np.ndarray]]:
        """Integrate F over [t, t + dt]: ``(x(t + dt), outputs during the step)``."""

    def is_finite(self, x: Any) -> np.ndarray:
        """Mask of trajectories whose state is finite (override for non-array states)."""
        return np.all(np.isfinite(x), axis=tuple(range(1, np.ndim(x)))) if np.ndim(x) > 1 else np.isfinite(x)


@dataclass
class SolverConfig:
    """Solver options (HyEQ's TSPAN/JSPAN/rule, plus the step size and the Zeno guard)."""

    dt: float = 1e-3
    duration: float = 10.0
    max_jumps: int = 1_000_000  #: JSPAN: a trajectory stops when j reaches this ("jump limit")
    priority: Priority = "jump"
    zeno_window: float = 1.0
    max_jumps_per_window: int = 100
    max_consecutive_jumps: int = 10

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.duration >= 0):
            raise ValueError(f"need dt > 0 and duration >= 0, got dt={self.dt}, duration={self.duration}")
        if self.priority not in ("jump", "flow"):
            raise ValueError(f"priority must be 'jump' or 'flow', got {self.priority!r}")

    @property
    def steps(self) -> int:
        return round(self.duration / self.dt)


Recorder = Callable[[int, float, np.ndarray, dict[str, np.ndarray]], None]


@dataclass
class HybridArc:
    """The result of ``solve``: final state, jump counters and termination of every trajectory."""

    x: Any
    t: float
    j: np.ndarray
    termination: np.ndarray  #: per trajectory: "" while still running at the end of TSPAN, else the cause
    terminated_at: np.ndarray  #: time of termination (nan when not terminated)
    jumps: list[tuple[float, int, int]] = field(default_factory=list)  #: (t, trajectory, j after the jump)

    @property
    def cause(self) -> str:
        """HyEQ-style termination cause of the whole run."""
        causes = sorted({c for c in self.termination.tolist() if c})
        return "end of TSPAN" if not causes else ", ".join(causes)


def solve(system: HybridSystem, x0: Any, config: SolverConfig, record: Recorder | None = None,
          batch_shape: tuple[int, ...] | None = None) -> HybridArc:
    """Solve H from x0 over [0, config.duration]; ``record(k, t_k, j_k, outputs_k)`` sees every flow step."""
    x = x0
    t = 0.0
    in_C, in_D, cache = system.sets(t, x)
    shape = in_C.shape if batch_shape is None else batch_shape
    j = np.zeros(shape, dtype=np.int64)
    window_jumps = np.zeros(shape, dtype=np.int64)
    active = np.ones(shape, dtype=bool)
    termination = np.full(shape, "", dtype=object)
    terminated_at = np.full(shape, np.nan)
    arc_jumps: list[tuple[float, int, int]] = []
    window_end = config.zeno_window

    def stop(mask: np.ndarray, cause: str) -> None:
        mask = mask & active
        termination[mask] = cause
        terminated_at[mask] = t
        active[mask] = False

    for k in range(config.steps + 1):
        t = k * config.dt
        if t >= window_end:
            window_jumps[:] = 0
            window_end += config.zeno_window
        consecutive = 0
        while True:
            jumping = (in_D if config.priority == "jump" else in_D & ~in_C) & active
            if not jumping.any():
                break
            if consecutive >= config.max_consecutive_jumps:
                stop(jumping, "zeno")
                break
            x, in_C, in_D, cache = system.jump(t, x, jumping, cache)
            j += jumping
            window_jumps += jumping
            consecutive += 1
            if jumping.size <= 16:
                arc_jumps.extend((t, int(i), int(j.flat[i])) for i in np.flatnonzero(jumping))
            stop(window_jumps > config.max_jumps_per_window, "zeno")
            stop(j >= config.max_jumps, "jump limit")
        stop(~(in_C | in_D), "left C u D")
        if k == config.steps or not active.any():
            break
        x, outputs = system.flow(t, x, config.dt, cache)
        if record is not None:
            record(k, t, j, outputs)
        t = (k + 1) * config.dt
        in_C, in_D, cache = system.sets(t, x)
        stop(~system.is_finite(x), "not finite")
    return HybridArc(x=x, t=t, j=j, termination=termination, terminated_at=terminated_at, jumps=arc_jumps)
