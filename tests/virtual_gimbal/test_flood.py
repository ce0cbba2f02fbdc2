"""10^5 random frames (random ids, lengths, payloads, some protocol ids) leave the emulator running and
correct."""

from __future__ import annotations

import random

import can
import pytest
from vg_harness import Harness, decoded

import firmware_protocol as fp


def test_random_flood_of_1e5_frames() -> None:
    h = Harness()
    h.run(0.15)
    rng = random.Random(42)
    n = 100_000
    for i in range(n):
        extended = rng.random() < 0.1
        ident = rng.getrandbits(29) if extended else (rng.randrange(0x0A0) if rng.random() < 0.5
                                                      else rng.getrandbits(11))
        frame = can.Message(arbitration_id=ident, data=rng.randbytes(rng.randint(0, 8)), is_extended_id=extended,
                            is_remote_frame=rng.random() < 0.01 and not extended, check=False)
        h.emu.receive(frame, h.t)
        if i % 100 == 0:
            h.t += 0.002
            h.out += h.emu.advance(h.t)
    stats = h.emu.stats
    assert stats.rx_frames == n
    handled = n - stats.rx_ignored - sum(stats.rx_malformed.values())
    assert 0 <= handled < n * 0.05  # random frames are mostly foreign or malformed
    assert stats.rx_malformed["length"] > 1000 and stats.rx_malformed["crc"] > 1000
    # Still running: feedback kept its rate through the flood (2 s of emulator time) ...
    times = {round(t, 9) for t, _ in decoded(h.out, fp.Feedback, 1) if t > 0.2}  # requests may add extras
    assert len(times) == pytest.approx((h.t - 0.2) * 500, abs=2)
    # ... and correct: recover from whatever the flood did (e-stops, enables), then a clean ramp.
    h.command(fp.Command.CLEAR_FAULTS)
    h.send(fp.encode_set_motion_limits(1, 6.0, 200.0, 0.1, 200))
    h.send(fp.encode_set_joint_limits(1, -1.5, 1.5, True, 201))
    h.command(fp.Command.DISABLE)
    h.command(fp.Command.ENABLE)
    assert h.emu.axes[1].state is fp.AxisState.ENABLED
    start_angle, start = h.emu.joint_angles()[0], h.t
    h.run(start + 0.5, rates=(0.4, 0.0, 0.0))
    assert h.emu.joint_angles()[0] - start_angle == pytest.approx(0.4 * (0.5 - 0.01), abs=0.01)
