"""Figures of simulation results (matplotlib, Agg backend: no display needed).

matplotlib is imported on first use only, so the CLI and the daemon start without it.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from .run import BatchResult


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trace(trace: dict[str, np.ndarray], path: str | Path, title: str = "") -> None:
    """Error (log scale), chart q(t) and |input| of one run on one figure."""
    t = trace["t"]
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    axes[0].semilogy(t, np.maximum(trace["error_deg"], 1e-9))
    axes[0].axhline(5.0, color="grey", lw=0.5, ls="--")
    axes[0].axhline(0.1, color="grey", lw=0.5, ls=":")
    axes[0].set_ylabel("error [deg]")
    axes[1].step(t, trace["q"], where="post")
    axes[1].set_ylabel("chart q")
    axes[2].plot(t, trace["input_norm"])
    axes[2].set_ylabel("|input|")
    axes[2].set_xlabel("t [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_histograms(result: BatchResult, path: str | Path, title: str = "") -> None:
    """Histograms of the settling times (5 and 0.1 deg), the final errors and the jump counts."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for data, label in ((result.t_5deg, "t to 5 deg"), (result.t_01deg, "t to 0.1 deg")):
        finite = data[np.isfinite(data)]
        axes[0].hist(finite, bins=50, alpha=0.6, label=f"{label} ({len(data) - len(finite)} never)")
    axes[0].set_xlabel("settling time [s]")
    axes[0].legend()
    axes[1].hist(np.log10(np.maximum(result.final_error_deg, 1e-12)), bins=50)
    axes[1].set_xlabel("log10 final error [deg]")
    axes[2].hist(result.jumps, bins=np.arange(result.jumps.max() + 2) - 0.5)
    axes[2].set_xlabel("jumps")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
