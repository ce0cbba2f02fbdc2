"""A socketcand-protocol hub on TCP: several python-can ``socketcand`` clients plus one in-process node.

Every frame a client sends goes to the in-process node (:meth:`SocketcandHub.bus`, a ``can.BusABC``, where
the emulated firmware sits) and to every other client, as on a CAN bus (no echo to the sender, like
socketcand with SocketCAN's default loopback); frames the in-process node sends go to every client.

Defences against python-can 4.6's client (see virtual_gimbal/README.md):
- the handshake race: after the rawmode ``< ok >`` a client gets no frame until it has read the ``< ok >``:
  for loopback peers, its receive queue in /proc/net/tcp is empty once the ``< ok >`` was acknowledged
  or 2 ms after it was sent (loopback delivers within microseconds; the peer may delay its ACK by 40 ms);
  or once it has sent a frame; or after ``handshake_grace`` s (peers we cannot inspect). Frames sent in
  that window do not reach the new client, as on a bus it had not yet joined;
- frames are written in the real server's format (:mod:`virtual_gimbal.socketcand_wire`);
- no ``< error >`` is ever sent to a raw-mode client (the client would raise on it); bad input is counted;
- a client that stops reading is disconnected once ``max_client_buffer`` bytes are pending, so it never
  blocks the hub or the emulator.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import select
import socket
import struct
import threading
import time
from collections import Counter
from pathlib import Path

import can

from virtual_gimbal.socketcand_wire import format_frame, parse_send, split_commands

log = logging.getLogger(__name__)

_HELLO, _OPENED, _PENDING, _RAW = "hello", "opened", "pending", "raw"
LOOPBACK_DELIVERY = 0.002  # s after which loopback data we sent is surely in the peer's receive queue


def _proc_address(host: str, port: int) -> str:
    return f"{struct.unpack('<I', socket.inet_aton(host))[0]:08X}:{port:04X}"


def loopback_peer_drained(sock: socket.socket, assume_delivered: bool) -> bool | None:
    """True if the peer of ``sock`` has read everything we sent: its receive queue is empty and our data
    was acknowledged (or ``assume_delivered``), from /proc/net/tcp (loopback IPv4 peers only); None when
    that cannot be known."""
    try:
        ours, peer = sock.getsockname(), sock.getpeername()
        ours_text, peer_text = _proc_address(*ours[:2]), _proc_address(*peer[:2])
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except (OSError, ValueError):
        return None
    unacked = unread = None
    for line in lines:
        fields = line.split()
        tx_queue, rx_queue = (int(x, 16) for x in fields[4].split(":"))
        if fields[1] == ours_text and fields[2] == peer_text:
            unacked = tx_queue
        elif fields[1] == peer_text and fields[2] == ours_text:
            unread = rx_queue
    if unacked is None or unread is None:
        return None
    return unread == 0 and (unacked == 0 or assume_delivered)


class _Client:
    def __init__(self, sock: socket.socket, peer: tuple) -> None:
        self.sock, self.peer = sock, peer
        self.state = _HELLO
        self.pending_since = 0.0
        self.rbuf = bytearray()
        self.wbuf = bytearray()
        self.lock = threading.Lock()
        self.closed = False


class HubBus(can.BusABC):
    """The hub's in-process node as a python-can bus: ``send`` reaches every client, ``recv`` returns the
    clients' frames."""

    def __init__(self, hub: SocketcandHub, channel: str) -> None:
        self._hub = hub
        self._rx: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self.channel_info = f"virtual-gimbal socketcand hub {channel}"
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._hub.broadcast(msg, origin=None)

    def deliver(self, msg: can.Message) -> None:
        """A frame from a client, for ``recv`` (called by the hub)."""
        self._rx.put(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._rx.get(timeout=timeout), False
        except queue.Empty:
            return None, False


class SocketcandHub:
    """The hub server; ``address`` is the bound ``(host, port)`` (port 0 picks a free one)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        channel: str = "vcan0",
        *,
        handshake_grace: float = 0.3,
        max_client_buffer: int = 1 << 20,
    ) -> None:
        self.channel = channel
        self.handshake_grace = handshake_grace
        self.max_client_buffer = max_client_buffer
        self.stats: Counter[str] = Counter()
        self._listener = socket.create_server((host, port), reuse_port=False)
        self._listener.setblocking(False)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._clients: tuple[_Client, ...] = ()
        self._bus = HubBus(self, channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="socketcand-hub", daemon=True)
        self._thread.start()
        log.info("socketcand hub serving %s on %s:%d", channel, *self.address)

    def bus(self) -> HubBus:
        """The in-process node (the emulator's bus)."""
        return self._bus

    @property
    def client_count(self) -> int:
        return sum(1 for c in self._clients if c.state == _RAW)

    def close(self) -> None:
        """Stop serving and disconnect every client."""
        self._stop.set()
        self._wake()
        self._thread.join(timeout=5)
        for client in self._clients:
            self._drop(client, "hub closed")
        self._listener.close()
        self._bus.shutdown()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> SocketcandHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ frame fan-out (any thread)
    def broadcast(self, frame: can.Message, origin: _Client | None) -> None:
        """Send ``frame`` to every raw-mode client except ``origin``."""
        line = format_frame(frame, time.time())
        for client in self._clients:
            if client is not origin and client.state == _RAW:
                self._write(client, line)

    def _write(self, client: _Client, data: bytes) -> None:
        with client.lock:
            if client.closed:
                return
            if client.wbuf:
                client.wbuf += data
            else:
                try:
                    sent = client.sock.send(data)
                except BlockingIOError:
                    sent = 0
                except OSError:
                    client.closed = True
                    self._wake()
                    return
                if sent < len(data):
                    client.wbuf += data[sent:]
                    self._wake()
            if len(client.wbuf) > self.max_client_buffer:
                client.closed = True
                self.stats["clients_dropped_slow"] += 1
                self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            self._wake_w.send(b"x")

    # ------------------------------------------------------------------ I/O loop (hub thread)
    def _loop(self) -> None:
        while not self._stop.is_set():
            clients = self._clients
            pending = any(c.state == _PENDING for c in clients)
            writers = [c.sock for c in clients if c.wbuf and not c.closed]
            readers = [self._listener, self._wake_r] + [c.sock for c in clients if not c.closed]
            try:
                readable, writable, _ = select.select(readers, writers, [], 0.002 if pending else 0.5)
            except (OSError, ValueError):  # a socket closed under us: rebuild the lists
                readable, writable = [], []
            by_sock = {c.sock: c for c in clients}
            for sock in readable:
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    with contextlib.suppress(BlockingIOError):
                        self._wake_r.recv(4096)
                elif sock in by_sock:
                    self._read(by_sock[sock])
            for sock in writable:
                if sock in by_sock:
                    self._flush(by_sock[sock])
            for client in clients:
                if client.closed:
                    self._drop(client, "closed")
                elif client.state == _PENDING:
                    self._maybe_promote(client)

    def _accept(self) -> None:
        try:
            sock, peer = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, peer)
        self._clients = (*self._clients, client)
        self.stats["clients_accepted"] += 1
        self._control(client, "< hi >")
        log.info("hub: client %s:%d connected", *peer[:2])

    def _control(self, client: _Client, text: str) -> None:
        with client.lock:
            try:
                client.sock.send(text.encode("ascii"))
            except OSError:
                client.closed = True

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            client.closed = True
            return
        client.rbuf += data
        for command in split_commands(client.rbuf):
            self._command(client, command)

    def _command(self, client: _Client, command: str) -> None:
        word = command.split(" ", 1)[0]
        if client.state == _HELLO and word == "open":
            if command.split()[1:] == [self.channel]:
                client.state = _OPENED
                self._control(client, "< ok >")
            else:
                self.stats["bad_channel"] += 1
                self._control(client, f"< error could not open bus {command[5:]} >")
        elif client.state == _OPENED and word == "rawmode":
            client.state, client.pending_since = _PENDING, time.monotonic()
            self._control(client, "< ok >")
        elif client.state in (_PENDING, _RAW) and word == "send":
            client.state = _RAW
            try:
                frame = parse_send(command)
            except ValueError:
                self.stats["bad_frames"] += 1
                return
            frame.timestamp = time.time()
            frame.channel = self.channel
            self.stats["frames_from_clients"] += 1
            self._bus.deliver(frame)
            self.broadcast(frame, origin=client)
        elif word == "echo":
            self._control(client, "< echo >")
        else:
            self.stats["bad_commands"] += 1

    def _maybe_promote(self, client: _Client) -> None:
        waited = time.monotonic() - client.pending_since
        drained = loopback_peer_drained(client.sock, assume_delivered=waited >= LOOPBACK_DELIVERY)
        if drained or (drained is None and waited >= self.handshake_grace):
            client.state = _RAW
            log.info("hub: client %s:%d in raw mode", *client.peer[:2])

    def _flush(self, client: _Client) -> None:
        with client.lock:
            try:
                sent = client.sock.send(client.wbuf)
            except BlockingIOError:
                return
            except OSError:
                client.closed = True
                return
            del client.wbuf[:sent]

    def _drop(self, client: _Client, why: str) -> None:
        with client.lock:
            client.closed = True
            with contextlib.suppress(OSError):
                client.sock.close()
        if client in self._clients:
            self._clients = tuple(c for c in self._clients if c is not client)
            log.info("hub: client %s:%d disconnected (%s)", *client.peer[:2], why)
