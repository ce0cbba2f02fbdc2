"""Codec speed: one control cycle = encode one broadcast rate frame + decode three feedback frames.

Compares the struct-based runtime codec with cantools on the same DBC (the baseline, in the same process)
and checks the budget of 20 us per cycle.

    python benchmarks/bench_protocol.py
"""

from __future__ import annotations

import sys
import timeit

import can

import firmware_protocol as fp
from firmware_protocol.crc import frame_crc

BUDGET_US = 20.0


def main() -> int:
    feedback = [fp.encode(fp.Feedback(node, 0.1 * node, -0.2, 7)) for node in (1, 2, 3)]
    counter = fp.RollingCounter()
    rate_msg = fp.DATABASE.get_message_by_name("RateCommand_1")
    feedback_msgs = [fp.DATABASE.get_message_by_frame_id(f.arbitration_id) for f in feedback]

    def fast_cycle() -> None:
        fp.encode_rate_command((0.1, -0.2, 0.3), counter.next())
        for frame in feedback:
            fp.decode(frame)

    def cantools_cycle() -> None:
        # cantools does not know the CRC: computing it is part of the fair comparison.
        c = counter.next()
        data = rate_msg.encode({"Rate0": 0.1, "Rate1": -0.2, "Rate2": 0.3, "Counter": c, "CRC": 0})
        sealed = data[:-1] + bytes((frame_crc(rate_msg.frame_id, data[:-1]),))
        can.Message(arbitration_id=rate_msg.frame_id, data=sealed, is_extended_id=False, check=False)
        for frame, msg in zip(feedback, feedback_msgs, strict=True):
            frame_crc(frame.arbitration_id, frame.data[:-1])
            msg.decode(frame.data)

    results = {}
    for name, fn in (("fast codec", fast_cycle), ("cantools", cantools_cycle)):
        n = 20_000
        best = min(timeit.repeat(fn, number=n, repeat=7)) / n * 1e6
        results[name] = best
        print(f"{name:>10}: {best:6.2f} us per cycle (1 rate encode + 3 feedback decodes, best of 7 x {n})")
    print(f"speed-up over cantools: {results['cantools'] / results['fast codec']:.1f}x; budget {BUDGET_US} us: "
          f"{'OK' if results['fast codec'] <= BUDGET_US else 'EXCEEDED'}")
    return 0 if results["fast codec"] <= BUDGET_US else 1


if __name__ == "__main__":
    sys.exit(main())
