"""``gimbal-ctl demo``: the README's main job. Simulates the hybrid controller from an antipodal start with
every law and atlas, prints a result table and writes a plot of error, chart and input."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gimbal_ctl.control import so3
from gimbal_ctl.sim.hybrid import SolverConfig
from gimbal_ctl.sim.run import simulate_batch, summary
from gimbal_ctl.sim.scenarios import make_controller

CASES = [(law, atlas) for law in ("saturated", "gradient", "second-order") for atlas in ("cayley", "log")]


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    x0 = so3.half_turn(np.array([1.0, 2.0, 3.0]))[None]  # angle exactly pi about a tilted axis
    config = SolverConfig(dt=1e-3, duration=12.0)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    print(f"{'law':<13} {'atlas':<7} {'final [deg]':>12} {'jumps':>5} {'t5 [s]':>7} {'t0.1 [s]':>8} {'peak |u|':>9}")
    for law, atlas in CASES:
        res, _, rec = simulate_batch(make_controller("so3", law, atlas), "so3", x0, config, trace=True)
        s = summary(res)
        print(f"{law:<13} {atlas:<7} {s['final_error_deg']:>12.2e} {s['jumps']:>5} {s['time_to_5deg_s']:>7.2f} "
              f"{s['time_to_0.1deg_s']:>8.2f} {s['peak_input']:>9.2f}")
        tr = rec.arrays()
        label = f"{law} / {atlas}"
        axes[0].semilogy(tr["t"], np.maximum(tr["error_deg"][:, 0], 1e-9), label=label)
        axes[1].step(tr["t"], tr["q"][:, 0], where="post", label=label)
        axes[2].semilogy(tr["t"], np.maximum(tr["input_norm"][:, 0], 1e-9), label=label)
    axes[0].set_ylabel("attitude error [deg]")
    axes[1].set_ylabel("chart q")
    axes[2].set_ylabel("|input|")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("hybrid attitude control from angle pi about (1, 2, 3)")
    fig.tight_layout()
    path = out / "demo.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the demonstration (prints a table, writes a plot)")
    p.add_argument("--out", default="demo-output", help="output directory (default demo-output)")
    p.set_defaults(run=run)
