"""A small, non-blocking sd_notify(3) client.

The service manager passes the address of its notification socket in ``NOTIFY_SOCKET`` (a file-system
path, or ``@name`` for the Linux abstract namespace) and, when ``WatchdogSec=`` is set, the watchdog
timeout in ``WATCHDOG_USEC`` (optionally restricted to one process by ``WATCHDOG_PID``). Messages are
newline-separated ``KEY=value`` assignments sent as one datagram each.

The PyPI ``sdnotify`` package is not used on purpose: it swallows every error silently, sends with a
blocking socket and ignores ``WATCHDOG_USEC``. Here every send is non-blocking (``MSG_DONTWAIT``), so a
full or missing socket can never stall the control loop; failures are counted in
:attr:`Notifier.failures` and logged once (the first one as a warning, later ones at debug level).

Typical use in a daemon::

    notifier = Notifier.from_environment()
    ...
    notifier.ready()                                # feedback valid on every axis
    notifier.status("tracking; faults: none")
    if notifier.watchdog_interval is not None:      # ping at WATCHDOG_USEC/2 while healthy
        ...
        notifier.watchdog()
    notifier.reloading(); ...; notifier.ready()     # SIGHUP: READY=1 again once reloaded
    notifier.stopping()                             # SIGTERM
"""

from __future__ import annotations

import logging
import os
import re
import socket
import time
from collections.abc import Mapping

__all__ = ["Notifier"]

_log = logging.getLogger(__name__)

_KEY = re.compile(r"[A-Z][A-Z0-9_]*\Z")


def _socket_address(value: str) -> bytes | None:
    """Map a ``NOTIFY_SOCKET`` value to a ``sendto`` address, ``None`` if it is not a Unix address.

    ``@name`` denotes the abstract namespace: the ``@`` is replaced by a leading NUL byte.
    """
    if value.startswith("@"):
        return b"\0" + os.fsencode(value[1:])
    if value.startswith("/"):
        return os.fsencode(value)
    return None


def _watchdog_usec(env: Mapping[str, str]) -> int | None:
    """The watchdog timeout in microseconds that applies to this process, or ``None``.

    ``None`` when ``WATCHDOG_USEC`` is unset, not a positive integer, or when ``WATCHDOG_PID`` names
    another process (the watchdog then belongs to it, per sd_watchdog_enabled(3)).
    """
    raw_usec = env.get("WATCHDOG_USEC")
    if raw_usec is None:
        return None
    try:
        usec = int(raw_usec)
    except ValueError:
        _log.warning("ignoring WATCHDOG_USEC=%r: not an integer", raw_usec)
        return None
    if usec <= 0:
        _log.warning("ignoring WATCHDOG_USEC=%r: not positive", raw_usec)
        return None
    raw_pid = env.get("WATCHDOG_PID")
    if raw_pid is not None:
        try:
            pid = int(raw_pid)
        except ValueError:
            _log.warning("ignoring the watchdog: WATCHDOG_PID=%r is not an integer", raw_pid)
            return None
        if pid != os.getpid():
            _log.info("watchdog is for PID %d, not this process (%d): not sending WATCHDOG=1", pid, os.getpid())
            return None
    return usec


class Notifier:
    """Sends sd_notify messages to the service manager; a no-op when there is none.

    Every sending method returns ``True`` if the datagram was handed to the kernel and ``False``
    otherwise (disabled notifier, watchdog not requested, or a send error). Send errors never raise:
    they increment :attr:`failures`, the first is logged as a warning and the rest at debug level.
    """

    def __init__(self, address: str | None = None, watchdog_usec: int | None = None) -> None:
        """Create a notifier for the socket ``address`` (a ``NOTIFY_SOCKET`` value).

        ``address=None`` gives a disabled notifier. ``watchdog_usec`` is the watchdog timeout this
        process must serve, ``None`` for no watchdog. Prefer :meth:`from_environment`.
        """
        self._address: bytes | None = None
        self._socket: socket.socket | None = None
        self._watchdog_usec = watchdog_usec if watchdog_usec is not None and watchdog_usec > 0 else None
        self.failures = 0
        """Number of messages that could not be sent."""
        if address is None:
            return
        target = _socket_address(address)
        if target is None:
            _log.warning("NOTIFY_SOCKET=%r is neither an absolute path nor @abstract: notifications off", address)
            return
        try:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        except OSError as exc:
            _log.warning("cannot create the notification socket (%s): notifications off", exc)
            return
        sock.setblocking(False)
        self._address = target
        self._socket = sock

    @classmethod
    def from_environment(cls, env: Mapping[str, str] = os.environ) -> Notifier:
        """Build a notifier from ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` in ``env``.

        Without ``NOTIFY_SOCKET`` (not started by systemd with ``Type=notify``) the notifier is disabled
        and every method is a no-op.
        """
        address = env.get("NOTIFY_SOCKET") or None
        if address is None:
            return cls()
        return cls(address, _watchdog_usec(env))

    @property
    def enabled(self) -> bool:
        """Whether a notification socket is configured."""
        return self._socket is not None

    @property
    def watchdog_interval(self) -> float | None:
        """Seconds between two ``WATCHDOG=1`` pings (half of ``WATCHDOG_USEC``), ``None`` if not required."""
        if self._socket is None or self._watchdog_usec is None:
            return None
        return self._watchdog_usec / 2e6

    def notify(self, **fields: object) -> bool:
        """Send the assignments ``KEY=value`` of ``fields``, in order, as one datagram.

        Keys must be upper-case sd_notify variable names and values must not contain a newline
        (:class:`ValueError` otherwise: that is a programming error, not a runtime condition).
        """
        if not fields:
            raise ValueError("notify() needs at least one field")
        lines = []
        for key, value in fields.items():
            if not _KEY.match(key):
                raise ValueError(f"invalid sd_notify variable name {key!r}")
            text = str(value)
            if "\n" in text:
                raise ValueError(f"value of {key} contains a newline")
            lines.append(f"{key}={text}")
        return self._send("\n".join(lines).encode())

    def ready(self) -> bool:
        """``READY=1``: start-up (or a reload) is complete."""
        return self.notify(READY=1)

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: keep-alive ping; sent only when a watchdog applies to this process."""
        if self.watchdog_interval is None:
            return False
        return self.notify(WATCHDOG=1)

    def status(self, text: str) -> bool:
        """``STATUS=text``: a one-line status shown by ``systemctl status``; line breaks become spaces."""
        return self.notify(STATUS=" ".join(text.splitlines()))

    def stopping(self) -> bool:
        """``STOPPING=1``: the service is shutting down."""
        return self.notify(STOPPING=1)

    def reloading(self) -> bool:
        """``RELOADING=1`` with ``MONOTONIC_USEC`` (CLOCK_MONOTONIC now), per sd_notify(3).

        Send :meth:`ready` again once the reload is finished.
        """
        return self.notify(RELOADING=1, MONOTONIC_USEC=time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000)

    def close(self) -> None:
        """Close the socket; the notifier is disabled afterwards."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> Notifier:
        """Return the notifier itself."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the notifier."""
        self.close()

    def _send(self, payload: bytes) -> bool:
        """Send one datagram without ever blocking; count and log a failure instead of raising."""
        if self._socket is None or self._address is None:
            return False
        try:
            self._socket.sendto(payload, socket.MSG_DONTWAIT, self._address)
        except OSError as exc:
            self.failures += 1
            if self.failures == 1:
                _log.warning("sd_notify send failed (%s); further failures are counted, not logged", exc)
            else:
                _log.debug("sd_notify send failed (%s), %d failures so far", exc, self.failures)
            return False
        return True
