"""Bus adapter: owns the python-can bus, opens it with backoff in a background thread, never raises.

The loop calls :meth:`BusAdapter.recv_nowait` and :meth:`send`; any exception from python-can (``CanError``
and its subclasses, ``OSError`` such as ``BrokenPipeError``, ``TimeoutError``, ``ValueError`` from a parser)
marks the bus lost: it is shut down and the connector thread reopens it, waiting ``reconnect_initial`` s
after the first failure and doubling up to ``reconnect_max``. Opening happens off the loop thread, so a
transport that is slow to connect never stalls the control loop.

socketcand (python-can 4.6.1 client defects, see the field notes): when no server listens, its constructor
spins a CPU for 10 s; so before each attempt the adapter probes ``host:port`` with a plain TCP connect
(0.5 s timeout) and only then builds the bus, keeping CPU bounded. A dead server is not detected by the
client (``recv`` returns None); the loop reports silence with :meth:`lost`. Its per-frame warnings are
silenced.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

import can

from .config import BusConfig, TimeoutsConfig

log = logging.getLogger("gimbal_ctl.bus")
PROBE_TIMEOUT = 0.5  # s
HANDSHAKE_TIMEOUT = 1.0  # s: socket timeout while a socketcand client handshakes (its recv has none)
logging.getLogger("can.interfaces.socketcand").setLevel(logging.CRITICAL)


class BusAdapter:
    """The bus seen by the loop. ``connected`` tells whether frames can flow; counters feed the status."""

    def __init__(self, config: BusConfig, timeouts: TimeoutsConfig,
                 on_frame_sent: Callable[[can.Message], None] | None = None,
                 on_frame_received: Callable[[can.Message], None] | None = None) -> None:
        self.config, self.timeouts = config, timeouts
        self._on_sent, self._on_received = on_frame_sent, on_frame_received
        self._bus: can.BusABC | None = None
        self._opened: can.BusABC | None = None  # handed over by the connector thread
        self._wanted = threading.Event()
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self.tx_frames = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self.connects = 0
        self.last_error = ""
        self.t_connected = -1.0
        self._thread = threading.Thread(target=self._connector, name="bus-connector", daemon=True)

    @property
    def connected(self) -> bool:
        return self._bus is not None

    def start(self) -> None:
        """Start connecting (returns at once)."""
        self._wanted.set()
        self._thread.start()

    def poll(self) -> bool:
        """Adopt a bus the connector opened; True when it just became connected. Call once per cycle."""
        if self._bus is None and self._opened is not None:
            with self._lock:
                self._bus, self._opened = self._opened, None
            self.t_connected = time.monotonic()
            return True
        return False

    def recv_nowait(self) -> can.Message | None:
        """The next received frame, or None when none is waiting (or the bus is down)."""
        bus = self._bus
        if bus is None:
            return None
        try:
            frame = bus.recv(0.0)
        except Exception as exc:  # python-can raises CanError, OSError, ValueError ... depending on the transport
            self.rx_errors += 1
            self.lost(f"receive failed: {type(exc).__name__}: {exc}")
            return None
        if frame is not None and self._on_received is not None:
            self._on_received(frame)
        return frame

    def send(self, frame: can.Message) -> bool:
        """Send one frame; False (and the bus marked lost) on any transport error."""
        bus = self._bus
        if bus is None:
            return False
        try:
            bus.send(frame)
        except Exception as exc:  # see recv_nowait
            self.tx_errors += 1
            self.lost(f"send failed: {type(exc).__name__}: {exc}")
            return False
        self.tx_frames += 1
        if self._on_sent is not None:
            self._on_sent(frame)
        return True

    def lost(self, reason: str) -> None:
        """Drop the current bus (if any) and let the connector reopen it: after a transport error, or when
        the loop sees no frame for ``timeouts.bus_silence`` (a dead socketcand server is silent, not an error)."""
        bus, self._bus = self._bus, None
        self.last_error = reason
        if bus is not None:
            log.warning("bus %s %s lost: %s; reconnecting", self.config.interface, self.config.channel, reason)
            _shutdown(bus)
            self._wanted.set()

    def close(self) -> None:
        """Stop the connector and shut the bus down."""
        self._closing.set()
        self._wanted.set()
        bus, self._bus = self._bus, None
        if bus is not None:
            _shutdown(bus)
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._lock:
            opened, self._opened = self._opened, None
        if opened is not None:
            _shutdown(opened)

    def stats(self) -> dict[str, object]:
        return {"connected": self.connected, "tx_frames": self.tx_frames, "tx_errors": self.tx_errors,
                "rx_errors": self.rx_errors, "connects": self.connects, "last_error": self.last_error}

    # --------------------------------------------------------------- connector thread
    def _connector(self) -> None:
        delay = self.timeouts.reconnect_initial
        failures = 0
        while True:
            self._wanted.wait()
            if self._closing.is_set():
                return
            try:
                bus = self._open()
            except Exception as exc:  # every failure mode of every interface: retry with backoff
                failures += 1
                self.last_error = f"connect failed: {type(exc).__name__}: {exc}"
                if failures == 1:
                    log.warning("cannot open bus %s %s (%s); retrying with backoff up to %g s",
                                self.config.interface, self.config.channel, self.last_error,
                                self.timeouts.reconnect_max)
                if self._closing.wait(delay):
                    return
                delay = min(2.0 * delay, self.timeouts.reconnect_max)
                continue
            with self._lock:
                if self._closing.is_set():
                    _shutdown(bus)
                    return
                self._opened = bus
            self.connects += 1
            log.info("bus %s %s open (attempt %d)", self.config.interface, self.config.channel, failures + 1)
            failures, delay = 0, self.timeouts.reconnect_initial
            self._wanted.clear()
            if self._closing.wait(delay):  # never reopen faster than the initial backoff
                return

    def _open(self) -> can.BusABC:
        kwargs = self.config.kwargs()
        if self.config.interface != "socketcand":
            return can.Bus(**kwargs)
        host, port = kwargs.get("host", "127.0.0.1"), int(kwargs.get("port", 29536))
        socket.create_connection((host, port), timeout=PROBE_TIMEOUT).close()
        previous = socket.getdefaulttimeout()
        socket.setdefaulttimeout(HANDSHAKE_TIMEOUT)  # bounds the client's blocking handshake reads
        try:
            return can.Bus(**kwargs)
        finally:
            socket.setdefaulttimeout(previous)


def _shutdown(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception as exc:  # a half-dead transport may fail to close; nothing else to do
        log.debug("bus shutdown failed: %s", exc)
