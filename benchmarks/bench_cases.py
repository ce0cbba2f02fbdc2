"""Speed targets of issue 5 (quadrotor and SE(3) landmark cases), timed as real ``gimbal-ctl`` processes.

Targets: ``simulate quadrotor`` (30 s figure-eight) and ``simulate se3`` (30 s) each under 5 s;
``montecarlo se3 --samples 1000`` (20 s each) under 60 s. Wall-clock times include the interpreter start and
imports; the median of ``--repeat`` runs is reported with its ratio to the target (< 1 meets it). The first
row, ``gimbal-ctl --help``, is the start-up baseline measured in the same run.

    .venv/bin/python benchmarks/bench_cases.py [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

CASES = [
    ("start-up baseline", ["--help"], None),
    ("simulate quadrotor, 30 s figure-eight", ["simulate", "quadrotor", "--duration", "30"], 5.0),
    ("  + --json --plot", ["simulate", "quadrotor", "--duration", "30", "--json", "{tmp}/q.json",
                           "--plot", "{tmp}/q.png"], 5.0),
    ("simulate se3, 30 s", ["simulate", "se3", "--duration", "30"], 5.0),
    ("  + --json --plot", ["simulate", "se3", "--duration", "30", "--json", "{tmp}/s.json",
                           "--plot", "{tmp}/s.png"], 5.0),
    ("simulate se3, 30 s, second order", ["simulate", "se3", "--duration", "30", "--law", "second-order"], 5.0),
]
MONTECARLO = [("saturated", "cayley"), ("saturated", "log"), ("gradient", "cayley"), ("second-order", "cayley")]


def _time(args: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "gimbal_ctl.cli", *args], check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per case (median), default 3")
    parser.add_argument("--quick", action="store_true", help="one Monte-Carlo case instead of four")
    opts = parser.parse_args()
    cases = list(CASES)
    for law, atlas in MONTECARLO[:1] if opts.quick else MONTECARLO:
        cases.append((f"montecarlo se3 1000 x 20 s, {law}/{atlas}",
                      ["montecarlo", "se3", "--samples", "1000", "--duration", "20", "--law", law, "--atlas", atlas],
                      60.0))
    missed = 0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'case':<48} {'median [s]':>10} {'target [s]':>10} {'ratio':>6}")
        for name, args, target in cases:
            args = [a.format(tmp=tmp) for a in args]
            t = _time(args, 1 if args[0] == "montecarlo" else opts.repeat)
            ok = target is None or t < target
            missed += not ok
            ratio = "" if target is None else f"{t / target:6.2f}"
            print(f"{name:<48} {t:10.2f} {'' if target is None else f'{target:10.0f}'} {ratio}"
                  f"{'' if ok else '  MISSED'}", flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
