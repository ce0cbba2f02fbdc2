"""sd_notify client: byte-exact datagrams on real sockets, environment parsing, non-blocking failures."""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gimbal_ctl.service.sdnotify import Notifier


def _receive(sock: socket.socket) -> bytes:
    """One datagram from ``sock``, failing the test after 2 s."""
    sock.settimeout(2.0)
    return sock.recv(65536)


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket bound to a file in tmp_path, with its NOTIFY_SOCKET value."""
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    yield sock, str(path)
    sock.close()


@pytest.fixture
def abstract_socket() -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket in the abstract namespace, with its ``@name`` NOTIFY_SOCKET value."""
    name = f"gimbal-ctl-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    yield sock, "@" + name
    sock.close()


def test_messages_are_byte_exact_on_a_path_socket(path_socket: tuple[socket.socket, str]) -> None:
    sock, address = path_socket
    with Notifier.from_environment({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "2000000"}) as notifier:
        assert notifier.enabled
        assert notifier.ready()
        assert _receive(sock) == b"READY=1"
        assert notifier.watchdog()
        assert _receive(sock) == b"WATCHDOG=1"
        assert notifier.status("tracking\nfaults: none")
        assert _receive(sock) == b"STATUS=tracking faults: none"
        assert notifier.stopping()
        assert _receive(sock) == b"STOPPING=1"
        assert notifier.notify(STATUS="idle", ERRNO=5)
        assert _receive(sock) == b"STATUS=idle\nERRNO=5"
        assert notifier.failures == 0


def test_reloading_carries_the_monotonic_clock(path_socket: tuple[socket.socket, str]) -> None:
    sock, address = path_socket
    notifier = Notifier(address)
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert notifier.reloading()
    after = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    first, second = _receive(sock).split(b"\n")
    assert first == b"RELOADING=1"
    key, value = second.split(b"=")
    assert key == b"MONOTONIC_USEC"
    assert before <= int(value) <= after


def test_abstract_namespace_address(abstract_socket: tuple[socket.socket, str]) -> None:
    sock, address = abstract_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": address})
    assert notifier.ready()
    assert _receive(sock) == b"READY=1"


def test_without_notify_socket_everything_is_a_no_op() -> None:
    notifier = Notifier.from_environment({"WATCHDOG_USEC": "1000000"})
    assert not notifier.enabled
    assert notifier.watchdog_interval is None
    assert not notifier.ready()
    assert not notifier.watchdog()
    assert not notifier.status("x")
    assert not notifier.reloading()
    assert notifier.failures == 0


def test_unusable_address_disables_the_notifier(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        notifier = Notifier.from_environment({"NOTIFY_SOCKET": "relative/notify.sock"})
    assert not notifier.enabled
    assert not notifier.ready()
    assert "NOTIFY_SOCKET" in caplog.text


@pytest.mark.parametrize(
    ("env", "interval"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 1.0),
        ({"WATCHDOG_USEC": "300000", "WATCHDOG_PID": str(os.getpid())}, 0.15),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "self"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "2s"}, None),
        ({"WATCHDOG_PID": str(os.getpid())}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_from_environment(
    path_socket: tuple[socket.socket, str], env: dict[str, str], interval: float | None
) -> None:
    sock, address = path_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": address, **env})
    assert notifier.watchdog_interval == (None if interval is None else pytest.approx(interval))
    assert notifier.watchdog() is (interval is not None)
    if interval is not None:
        assert _receive(sock) == b"WATCHDOG=1"


def test_no_watchdog_ping_when_the_watchdog_is_for_another_pid(path_socket: tuple[socket.socket, str]) -> None:
    sock, address = path_socket
    notifier = Notifier.from_environment(
        {"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    )
    assert not notifier.watchdog()
    assert notifier.ready()
    assert _receive(sock) == b"READY=1"  # the first datagram: no WATCHDOG=1 was queued before it


def test_missing_socket_does_not_raise_and_is_logged_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": str(tmp_path / "absent.sock")})
    assert notifier.enabled
    with caplog.at_level(logging.WARNING, logger="gimbal_ctl.service.sdnotify"):
        assert not notifier.ready()
        assert not notifier.status("still nobody listening")
        assert not notifier.stopping()
    assert notifier.failures == 3
    assert len(caplog.records) == 1
    assert caplog.records[0].levelno == logging.WARNING


def test_full_socket_neither_blocks_nor_raises(path_socket: tuple[socket.socket, str]) -> None:
    sock, address = path_socket
    notifier = Notifier(address, watchdog_usec=1_000_000)
    start = time.monotonic()
    results = [notifier.watchdog() for _ in range(2000)]  # nobody reads: the receive queue fills up
    elapsed = time.monotonic() - start
    assert elapsed < 1.0
    assert not all(results)
    assert notifier.failures == results.count(False) > 0
    sock.setblocking(False)
    assert sock.recv(64) == b"WATCHDOG=1"  # what was queued before the queue filled is intact


def test_invalid_fields_are_programming_errors(path_socket: tuple[socket.socket, str]) -> None:
    _, address = path_socket
    notifier = Notifier(address)
    with pytest.raises(ValueError, match="at least one"):
        notifier.notify()
    with pytest.raises(ValueError, match="variable name"):
        notifier.notify(ready=1)
    with pytest.raises(ValueError, match="newline"):
        notifier.notify(STATUS="a\nb")


def test_close_disables_the_notifier(path_socket: tuple[socket.socket, str]) -> None:
    _, address = path_socket
    notifier = Notifier(address, watchdog_usec=1_000_000)
    notifier.close()
    assert not notifier.enabled
    assert notifier.watchdog_interval is None
    assert not notifier.ready()
    assert notifier.failures == 0
