"""Emulator timing over the socketcand hub: 3 axes x 1 kHz feedback, measured by a python-can client.

Starts ``virtual-gimbal --interface socketcand --serve 127.0.0.1:0 --feedback-hz 1000`` in its own process,
connects python-can's socketcand client, and for ``--seconds`` (default 60) records every Feedback frame's
arrival. Per node the counter gives the frame index k (unwrapped); the schedule is ``t0 + k / 1000`` with t0
the earliest ``arrival - k / 1000`` (so lateness >= 0 includes the hub, TCP and client latency). Also
reports the hub's own send-time lateness (the frame timestamp the hub writes), lost frames and the
emulator process's CPU use (utime + stime from /proc over the window).

    python benchmarks/bench_emulator.py --seconds 60
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

import firmware_protocol as fp

RATE_HZ = 1000.0


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    proc = subprocess.Popen(
        [sys.executable, "-m", "virtual_gimbal.cli", "--interface", "socketcand", "--channel", "vcan0",
         "--serve", "127.0.0.1:0", "--feedback-hz", str(RATE_HZ), "--log-level", "WARNING"],
        stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
        bus = can.Bus(interface="socketcand", host=host, port=int(port), channel="vcan0", tcp_tune=True)
        arrivals: dict[int, list[tuple[int, float, float]]] = {1: [], 2: [], 3: []}
        last: dict[int, tuple[int, int]] = {}
        time.sleep(0.5)  # boot
        while bus.recv(0) is not None:
            pass
        cpu0, wall0 = _cpu_seconds(proc.pid), time.monotonic()
        end = wall0 + args.seconds
        while time.monotonic() < end:
            frame = bus.recv(0.1)
            if frame is None:
                continue
            now = time.time()
            try:
                msg = fp.decode(frame)
            except fp.DecodeError:
                continue
            if not isinstance(msg, fp.Feedback):
                continue
            k = 0
            if msg.node in last:
                prev_k, prev_c = last[msg.node]
                k = prev_k + (msg.counter - prev_c) % 256
            last[msg.node] = (k, msg.counter)
            arrivals[msg.node].append((k, now, frame.timestamp))
        cpu = _cpu_seconds(proc.pid) - cpu0
        wall = time.monotonic() - wall0
        bus.shutdown()
    finally:
        proc.terminate()
        proc.wait(10)
    total = within = lost = 0
    hub_late_all, late_all = [], []
    for node, rows in arrivals.items():
        k = np.array([r[0] for r in rows], dtype=float)
        arrival = np.array([r[1] for r in rows])
        hub_time = np.array([r[2] for r in rows])
        sched = k / RATE_HZ
        t0 = np.min(arrival - sched)
        late = arrival - sched - t0
        hub_late = hub_time - sched - np.min(hub_time - sched)
        late_all.append(late)
        hub_late_all.append(hub_late)
        total += len(rows)
        within += int(np.sum(late <= 1e-3))
        lost += int(k[-1] + 1 - len(rows))
        print(f"node {node}: {len(rows)} frames, {int(k[-1] + 1 - len(rows))} lost, "
              f"rate {(len(rows) - 1) / (arrival[-1] - arrival[0]):.2f} Hz")
    late, hub_late = np.concatenate(late_all), np.concatenate(hub_late_all)
    pct = lambda x, q: np.percentile(x, q) * 1e6  # noqa: E731
    print(f"client arrival lateness us: median {pct(late, 50):.0f}  p99 {pct(late, 99):.0f}  "
          f"p99.9 {pct(late, 99.9):.0f}  max {late.max() * 1e6:.0f}")
    print(f"hub send lateness us:       median {pct(hub_late, 50):.0f}  p99 {pct(hub_late, 99):.0f}  "
          f"p99.9 {pct(hub_late, 99.9):.0f}  max {hub_late.max() * 1e6:.0f}")
    print(f"within 1 ms of schedule: {100.0 * within / total:.3f} % of {total} frames ({lost} lost)")
    print(f"emulator CPU: {100.0 * cpu / wall:.1f} % of one core over {wall:.1f} s")
    return 0 if within / total >= 0.999 and lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
