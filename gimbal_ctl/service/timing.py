"""Loop timing: a fixed-rate ticker on the monotonic clock, and cheap latency statistics.

Cycle ``k`` is due at ``t0 + k T``. :meth:`Ticker.wait` sleeps to the deadline minus ``spin`` and then
busy-waits (field notes: plain sleeps wake 0.1-2 ms late). A cycle *misses* its deadline when its work ends
after the next cycle is due; when the loop falls more than one period behind, the missed cycles are skipped
(counted as misses), never bunched.
"""

from __future__ import annotations

import time


class Ticker:
    """Fixed-rate cycle clock: ``period`` s, busy-wait ``spin`` s before each deadline when ``precise``."""

    def __init__(self, period: float, spin: float) -> None:
        self.period, self.spin = period, spin
        self.k = 0
        self.t0 = time.monotonic()
        self.cycles = 0
        self.misses = 0
        self.wake_late = LatencyStats()  # s: wake time - deadline

    @property
    def deadline(self) -> float:
        return self.t0 + self.k * self.period

    def set_period(self, period: float) -> None:
        """Change the period from the next cycle on (re-anchors the grid at the current deadline)."""
        self.t0, self.k, self.period = self.deadline, 0, period

    def wait(self, precise: bool) -> float:
        """Sleep until the current deadline (busy-wait the last ``spin`` s if ``precise``); returns the time."""
        deadline = self.deadline
        now = time.monotonic()
        spin = self.spin if precise else 0.0
        if deadline - spin > now:
            time.sleep(deadline - spin - now)
        now = time.monotonic()
        while now < deadline:
            now = time.monotonic()
        self.wake_late.add(now - deadline)
        return now

    def done(self) -> None:
        """End of the cycle's work: count a miss if the next deadline has passed, skip cycles if far behind."""
        self.cycles += 1
        self.k += 1
        now = time.monotonic()
        behind = now - self.deadline
        if behind > 0.0:
            self.misses += 1
            if behind > self.period:
                skipped = int(behind / self.period)
                self.k += skipped
                self.misses += skipped

    def stats(self) -> dict[str, object]:
        """Timing figures for the status reply."""
        return {"rate_hz": 1.0 / self.period, "cycles": self.cycles, "deadline_misses": self.misses,
                "wake_late_us": self.wake_late.summary(1e6)}


class LatencyStats:
    """A histogram of durations since start: 5 us bins up to 20 ms plus an overflow bin, and the maximum.

    :meth:`add` is one division and one list increment (no allocation, nothing that holds the GIL long), so
    the loop can record every cycle; :meth:`summary` derives percentiles from the counts on request.
    """

    BIN = 5e-6  # s
    BINS = 4000  # 20 ms

    def __init__(self) -> None:
        self.counts = [0] * (self.BINS + 1)
        self.count = 0
        self.max = 0.0

    def add(self, x: float) -> None:
        i = int(x / self.BIN)
        self.counts[i if 0 <= i < self.BINS else self.BINS] += 1
        self.count += 1
        if x > self.max:
            self.max = x

    def percentile(self, p: float) -> float:
        """The upper edge of the bin holding the ``p``-th percentile (s); the maximum if it overflowed."""
        rank, seen = p / 100.0 * self.count, 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= rank and c:
                return self.max if i == self.BINS else min((i + 1) * self.BIN, self.max)
        return self.max

    def summary(self, scale: float = 1.0) -> dict[str, float | int]:
        """``{"n", "p50", "p99", "max"}`` times ``scale`` (e.g. 1e6 for us); ``{"n": 0}`` when empty."""
        if self.count == 0:
            return {"n": 0}
        return {"n": self.count, "p50": round(self.percentile(50) * scale, 1),
                "p99": round(self.percentile(99) * scale, 1), "p99.9": round(self.percentile(99.9) * scale, 1),
                "max": round(self.max * scale, 1)}
