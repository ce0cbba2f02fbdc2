"""The emulator on Linux SocketCAN (vcan0). Skipped, with the reason, where the kernel has no AF_CAN or
no vcan0; runs wherever ``ip link add dev vcan0 type vcan && ip link set vcan0 up`` is possible."""

from __future__ import annotations

import errno
import socket
import time

import can
import pytest

import firmware_protocol as fp
from virtual_gimbal.emulator import EmulatorConfig
from virtual_gimbal.runner import start_emulator


def _socketcan_unavailable(channel: str) -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux)"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return f"kernel has no AF_CAN (errno {exc.errno}: {exc.strerror}); SocketCAN tests need CAN support"
        return f"cannot open a CAN socket: {exc}"
    try:
        sock.bind((channel,))
    except OSError as exc:
        return f"no SocketCAN interface {channel} ({exc.strerror}); create it with: ip link add dev {channel} type vcan"
    finally:
        sock.close()
    return None


REASON = _socketcan_unavailable("vcan0")
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def test_enable_and_rate_over_vcan0() -> None:
    emulator_bus = can.Bus(interface="socketcan", channel="vcan0")
    client = can.Bus(interface="socketcan", channel="vcan0")
    try:
        with start_emulator(emulator_bus, EmulatorConfig.default(boot_time=0.05)) as runner:
            time.sleep(0.1)
            client.send(fp.encode_axis_command(0, fp.Command.ENABLE, 0))
            counter = fp.RollingCounter()
            for _ in range(50):
                client.send(fp.encode_rate_command((0.0, 0.3, 0.0), counter.next()))
                time.sleep(0.01)
            assert runner.snapshot()["joint_angles"][1] > 0.1
            feedback = []
            while (frame := client.recv(0.2)) is not None and len(feedback) < 10:
                msg = fp.decode(frame)
                if isinstance(msg, fp.Feedback) and msg.node == 2:
                    feedback.append(msg.angle)
            assert feedback and feedback[-1] > 0.1
    finally:
        client.shutdown()
        emulator_bus.shutdown()
