"""Feedback tracking on real protocol frames: calibration, counters, malformed and foreign frames, reboots."""

import math

import can
import pytest

import firmware_protocol as fp
from gimbal_ctl.service.config import AxisConfig
from gimbal_ctl.service.feedback import FeedbackTracker

AXES = (AxisConfig("pitch", 1), AxisConfig("roll", 2, sign=-1.0, offset=0.1), AxisConfig("yaw", 3))


def feedback(node, angle, counter, velocity=0.0):
    return fp.encode(fp.Feedback(node=node, angle=angle, velocity=velocity, counter=counter))


def heartbeat(node, state, counter, faults=fp.Fault.NONE):
    return fp.encode(fp.Heartbeat(node=node, state=state, faults=faults, protocol_version=fp.PROTOCOL_VERSION,
                                  flags=fp.Flag(0), rx_errors=0, counter=counter))


def test_calibrated_angles_and_receipt_times():
    fb = FeedbackTracker(AXES)
    assert fb.handle(feedback(1, 0.5, 1), now=10.0)
    assert fb.handle(feedback(2, 0.3, 1, velocity=0.2), now=10.001)
    assert fb.lam[0] == pytest.approx(0.5, abs=1e-6)
    assert fb.lam[1] == pytest.approx(-(0.3 - 0.1), abs=1e-6)  # sign * (encoder - offset)
    assert fb.axes[1].velocity == pytest.approx(-0.2, abs=1e-3)
    assert fb.axes[1].t_feedback == 10.001 and math.isinf(fb.axes[2].t_feedback)


def test_counter_rules_repeated_and_stale_are_dropped():
    fb = FeedbackTracker(AXES)
    assert fb.handle(feedback(1, 0.1, 10), 1.0)
    assert not fb.handle(feedback(1, 0.2, 10), 1.1)  # repeated
    assert not fb.handle(feedback(1, 0.3, 9), 1.2)   # stale
    assert fb.lam[0] == pytest.approx(0.1, abs=1e-6) and fb.axes[0].t_feedback == 1.0
    assert (fb.repeated, fb.stale) == (1, 1)
    assert fb.handle(feedback(1, 0.4, 12), 1.3)  # lost frames in between are fine


def test_malformed_frames_are_counted_by_reason_and_dropped():
    fb = FeedbackTracker(AXES)
    good = feedback(1, 0.1, 1)
    bad_crc = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:7]) + bytes([good.data[7] ^ 0x5A]),
                          is_extended_id=False)
    short = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:6]), is_extended_id=False)
    assert not fb.handle(bad_crc, 1.0) and not fb.handle(short, 1.0)
    assert fb.malformed == {"CRC": 1, "LENGTH": 1}
    assert "0x021" in fb.last_malformed and math.isinf(fb.axes[0].t_feedback)
    assert fb.handle(good, 1.1)  # the corrupt frames did not consume the counter


def test_foreign_frames_are_ignored():
    fb = FeedbackTracker(AXES)
    assert not fb.handle(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False), 1.0)
    assert not fb.handle(feedback(9, 0.1, 1), 1.0)  # a node that is not ours
    assert not fb.handle(fp.encode_rate_command((0.1, 0.2, 0.3), 1), 1.0)  # a host frame
    assert fb.foreign == 3 and not fb.malformed


def test_heartbeat_state_and_reboot_resets_counter_checks():
    fb = FeedbackTracker(AXES)
    fb.handle(heartbeat(2, fp.AxisState.ENABLED, 200), 1.0)
    fb.handle(feedback(2, 0.2, 200), 1.0)
    assert fb.axes[1].state is fp.AxisState.ENABLED
    fb.handle(heartbeat(2, fp.AxisState.FAULT, 201, fp.Fault.OVERCURRENT), 1.1)
    assert fb.axes[1].state is fp.AxisState.FAULT and fb.axes[1].faults == fp.Fault.OVERCURRENT
    # the node reboots: its counters restart at 0, which would be STALE against 200/201
    fb.handle(heartbeat(2, fp.AxisState.BOOTING, 0), 2.0)
    assert fb.axes[1].state is fp.AxisState.BOOTING
    assert fb.handle(feedback(2, 0.25, 1), 2.1)


def test_version_frame_checks_the_protocol_hash():
    fb = FeedbackTracker(AXES)
    fb.handle(fp.encode(fp.Version(node=1, protocol_version=fp.PROTOCOL_VERSION, firmware_major=1,
                                   firmware_minor=0, protocol_hash=fp.PROTOCOL_HASH)), 1.0)
    fb.handle(fp.encode(fp.Version(node=2, protocol_version=fp.PROTOCOL_VERSION, firmware_major=1,
                                   firmware_minor=0, protocol_hash=fp.PROTOCOL_HASH ^ 1)), 1.0)
    assert fb.axes[0].protocol_ok is True and fb.axes[1].protocol_ok is False and fb.axes[2].protocol_ok is None


def test_stale_axes_names_each_axis():
    fb = FeedbackTracker(AXES)
    for node in (1, 2, 3):
        fb.handle(feedback(node, 0.0, 1), 1.0)
        fb.handle(heartbeat(node, fp.AxisState.DISABLED, 1), 1.0)
    assert fb.stale_axes(1.01, 0.05, 0.5) == []
    fb.handle(feedback(1, 0.0, 2), 1.2)
    fb.handle(feedback(2, 0.0, 2), 1.2)
    assert fb.stale_axes(1.21, 0.05, 0.5) == ["yaw: no valid feedback for 0.210 s"]
    assert fb.stale_axes(1.6, 1.0, 0.5)[0].startswith("pitch: no valid heartbeat for 0.600 s")
