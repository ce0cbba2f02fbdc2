"""The socketcand hub with real python-can socketcand clients over loopback TCP."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Iterator

import can
import pytest

from virtual_gimbal.hub import SocketcandHub

logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


@pytest.fixture
def hub() -> Iterator[SocketcandHub]:
    with SocketcandHub("127.0.0.1", 0, "vcan0") as server:
        yield server


def _client(hub: SocketcandHub) -> can.BusABC:
    return can.Bus(interface="socketcand", host=hub.address[0], port=hub.address[1], channel="vcan0")


def _recv_all(bus: can.BusABC, timeout: float = 0.3) -> list[can.Message]:
    frames = []
    while (frame := bus.recv(timeout)) is not None:
        frames.append(frame)
    return frames


def _wait(predicate, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_fan_out_without_echo(hub: SocketcandHub) -> None:
    a, b, c = (_client(hub) for _ in range(3))
    try:
        assert _wait(lambda: hub.client_count == 3)
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x041, data=b"", is_extended_id=False))  # zero-length request
        a.send(can.Message(arbitration_id=0x1ABCDE, data=b"\xff" * 8, is_extended_id=True))
        expected = [(0x123, False, b"\x01\x02\x03"), (0x041, False, b""), (0x1ABCDE, True, b"\xff" * 8)]
        for bus in (b, c):
            got = [(f.arbitration_id, f.is_extended_id, bytes(f.data)) for f in _recv_all(bus)]
            assert got == expected
        local = [hub.bus().recv(1.0) for _ in range(3)]
        assert [(f.arbitration_id, f.is_extended_id, bytes(f.data)) for f in local] == expected
        assert _recv_all(a, 0.2) == []  # no echo to the sender
        hub.bus().send(can.Message(arbitration_id=0x7FF, data=b"\x55", is_extended_id=False))
        for bus in (a, b, c):
            frame = bus.recv(2.0)
            assert (frame.arbitration_id, bytes(frame.data)) == (0x7FF, b"\x55")
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_clients_connect_while_frames_stream(hub: SocketcandHub) -> None:
    """The handshake race: a frame right behind the rawmode ``< ok >`` would break python-can's open."""
    stop = threading.Event()

    def stream() -> None:
        while not stop.is_set():
            hub.bus().send(can.Message(arbitration_id=0x021, data=b"\x00" * 8, is_extended_id=False))
            time.sleep(0.0002)

    streamer = threading.Thread(target=stream)
    streamer.start()
    clients = []
    try:
        for _ in range(8):
            clients.append(_client(hub))  # raises CanError on the race
        for bus in clients:
            assert bus.recv(2.0) is not None
    finally:
        stop.set()
        streamer.join()
        for bus in clients:
            bus.shutdown()


def _raw_handshake(hub: SocketcandHub, rcvbuf: int | None = None) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(2)
    sock.connect(hub.address)
    assert sock.recv(64) == b"< hi >"
    sock.sendall(b"< open vcan0 >")
    assert sock.recv(64) == b"< ok >"
    sock.sendall(b"< rawmode >")
    assert sock.recv(64) == b"< ok >"
    return sock


def test_garbage_input_is_counted_and_survived(hub: SocketcandHub) -> None:
    listener = _client(hub)
    assert _wait(lambda: hub.client_count == 1)
    sock = _raw_handshake(hub)
    try:
        sock.sendall(b"\x00\xffnot a command< bogus >< send 123 2 aa >< send 123 1 1ff >< send 321 1 7 >")
        frame = listener.recv(2.0)
        assert (frame.arbitration_id, bytes(frame.data)) == (0x321, b"\x07")
        assert hub.stats["bad_frames"] == 2 and hub.stats["bad_commands"] == 1
    finally:
        sock.close()
        listener.shutdown()


def test_a_client_that_stops_reading_is_dropped_not_waited_for() -> None:
    with SocketcandHub("127.0.0.1", 0, "vcan0", max_client_buffer=64 * 1024) as hub:
        stalled = _raw_handshake(hub, rcvbuf=4096)
        reader = _client(hub)
        try:
            assert _wait(lambda: hub.client_count == 2)
            start = time.monotonic()
            for i in range(400_000):
                hub.bus().send(can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little"), is_extended_id=False))
                if i % 1000 == 0:
                    _recv_all(reader, 0.0)
                    if hub.stats["clients_dropped_slow"]:
                        break
            assert time.monotonic() - start < 30  # never blocked on the stalled client
            assert _wait(lambda: hub.stats["clients_dropped_slow"] == 1)
            assert _wait(lambda: hub.client_count == 1)
            hub.bus().send(can.Message(arbitration_id=0x101, data=b"", is_extended_id=False))
            assert any(f.arbitration_id == 0x101 for f in _recv_all(reader, 0.5))
        finally:
            stalled.close()
            reader.shutdown()


def test_wrong_channel_is_refused(hub: SocketcandHub) -> None:
    with pytest.raises(can.CanError):
        can.Bus(interface="socketcand", host=hub.address[0], port=hub.address[1], channel="can7")
