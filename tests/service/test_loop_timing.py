"""Loop timing: fixed-rate ticker, deadline misses and skipping, latency statistics."""

import time

from gimbal_ctl.service.timing import LatencyStats, Ticker


def test_ticker_keeps_the_rate_on_absolute_deadlines():
    ticker = Ticker(0.002, 0.0003)
    start = time.monotonic()
    for _ in range(100):
        ticker.wait(precise=True)
        ticker.done()
    elapsed = time.monotonic() - start
    assert 0.19 < elapsed < 0.3  # 100 cycles of 2 ms: no drift from sleeping relative periods
    assert ticker.cycles == 100


def test_overrun_counts_misses_and_skips_cycles():
    ticker = Ticker(0.001, 0.0)
    ticker.wait(precise=False)
    time.sleep(0.0055)  # a cycle that takes 5.5 periods
    ticker.done()
    assert ticker.misses >= 5  # the overrun and the skipped cycles
    k = ticker.k
    now = ticker.wait(precise=False)
    assert now >= ticker.deadline and k >= 5  # the next deadline is in the future again, not bunched
    assert now - time.monotonic() < 0.001


def test_latency_stats_histogram():
    stats = LatencyStats()
    assert stats.summary() == {"n": 0}
    for i in range(1000):
        stats.add(i * 1e-6)  # 0 .. 999 us
    stats.add(0.5)  # one overflow: 500 ms
    s = stats.summary(1e6)
    assert s["n"] == 1001 and s["max"] == 500000.0
    assert 495 <= s["p50"] <= 505 and 985 <= s["p99"] <= 995  # 5 us bins
    assert s["p99.9"] <= 1000.0
    stats.add(0.6)
    assert stats.percentile(100) == 0.6
