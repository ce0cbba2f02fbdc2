"""The control socket: a Unix stream socket serving newline-delimited JSON, in its own thread.

Security: the socket file is created with mode 0660 and group ``control.group``, so only its members (and
root) can connect; in addition each connection's peer credentials (``SO_PEERCRED``) are checked: uid 0, the
daemon's own uid, or a member of the group (primary or supplementary). Anyone else gets one error reply and
is disconnected. There is no network listener.

Robustness: non-blocking sockets on one selector; a request line longer than ``max_request_bytes``, invalid
UTF-8/JSON or a bad request gets an error reply and the connection stays usable (an over-long line is
discarded up to its newline); at most ``MAX_CLIENTS`` connections, at most ``MAX_OUTPUT`` bytes of unread
replies per client. Requests the loop must act on are queued to it and answered when it has acted (it
answers within one cycle); status is built from the loop's counters without involving it.
"""

from __future__ import annotations

import contextlib
import grp
import json
import logging
import os
import pwd
import selectors
import socket
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("gimbal_ctl.server")
MAX_CLIENTS = 32
MAX_OUTPUT = 1 << 20  # bytes of unsent replies before a client is dropped
_UCRED = struct.Struct("3i")

Handler = Callable[[Any], dict[str, Any]]


class ControlSocketError(RuntimeError):
    """The control socket cannot be set up (path, group, another daemon); the message says which."""


def _group_gid(group: str) -> int:
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise ControlSocketError(f"control.group: the group {group!r} does not exist (create it, e.g. "
                                 f"`groupadd --system {group}`, or set control.group)") from None


def peer_allowed(uid: int, gid: int, group_gid: int) -> bool:
    """Whether a peer (uid, primary gid) may use the socket: root, our own uid, or a member of the group."""
    if uid in (0, os.geteuid()) or gid == group_gid:
        return True
    try:
        name = pwd.getpwuid(uid).pw_name
        return group_gid in os.getgrouplist(name, gid)
    except (KeyError, OSError):
        return False


class _Client:
    __slots__ = ("discarding", "inbuf", "outbuf", "sock")

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.inbuf, self.outbuf, self.discarding = sock, bytearray(), bytearray(), False


class ControlServer:
    """Serves ``handler(request_obj) -> reply`` on the Unix socket ``path``; :meth:`start` / :meth:`close`."""

    def __init__(self, path: str, group: str, max_request_bytes: int, handler: Handler) -> None:
        self.path, self.max_request = path, max_request_bytes
        self.handler = handler
        self.group_gid = _group_gid(group)
        self.requests = 0
        self.errors = 0
        self.refused_peers = 0
        self._sel = selectors.DefaultSelector()
        self._listener = self._listen(path)
        self._wake_r, self._wake_w = socket.socketpair()
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="control-socket", daemon=True)

    def _listen(self, path: str) -> socket.socket:
        directory = Path(path).parent
        if not directory.is_dir():
            raise ControlSocketError(f"control.socket: directory {directory} does not exist (systemd creates "
                                     f"/run/gimbal-ctl with RuntimeDirectory=gimbal-ctl)")
        if os.path.exists(path):
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(path)
            except OSError:
                os.unlink(path)  # stale socket of a daemon that died
            else:
                raise ControlSocketError(f"control.socket: {path} is in use: another gimbal-ctl daemon is running")
            finally:
                probe.close()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old_umask = os.umask(0o117)  # the file is never accessible beyond 0660, even for an instant
        try:
            sock.bind(path)
        except OSError as exc:
            sock.close()
            raise ControlSocketError(f"control.socket: cannot bind {path}: {exc.strerror}") from exc
        finally:
            os.umask(old_umask)
        try:
            os.chown(path, -1, self.group_gid)
            os.chmod(path, 0o660)
        except OSError as exc:
            sock.close()
            os.unlink(path)
            raise ControlSocketError(f"control.group: cannot give {path} to gid {self.group_gid}: {exc.strerror} "
                                     f"(the daemon's user must belong to the group)") from exc
        sock.listen(64)
        sock.setblocking(False)
        return sock

    def stats(self) -> dict[str, int]:
        """Counters for the status reply: requests (lines), error replies, refused peers, open connections."""
        return {"requests": self.requests, "errors": self.errors, "refused_peers": self.refused_peers,
                "clients": len(self._sel.get_map()) - 2}

    def start(self) -> None:
        self._thread.start()
        log.info("control socket %s (mode 0660, gid %d)", self.path, self.group_gid)

    def close(self) -> None:
        """Stop serving, close every connection and remove the socket file."""
        self._closing = True
        self._wake_w.send(b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()  # type: ignore[union-attr]
        self._sel.close()
        self._wake_w.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    # --------------------------------------------------------------- thread
    def _run(self) -> None:
        while not self._closing:
            for key, events in self._sel.select(timeout=1.0):
                if key.data == "wake":
                    return
                if key.data is None:
                    self._accept()
                    continue
                client: _Client = key.data
                try:
                    if events & selectors.EVENT_READ:
                        self._read(client)
                    if events & selectors.EVENT_WRITE and client.sock.fileno() >= 0:
                        self._flush(client)
                except OSError:
                    self._drop(client)

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
        if len(self._sel.get_map()) - 2 >= MAX_CLIENTS or not peer_allowed(uid, gid, self.group_gid):
            self.refused_peers += 1
            reason = ("too many clients" if peer_allowed(uid, gid, self.group_gid) else
                      f"permission denied: uid {uid} is not in the control group (gid {self.group_gid})")
            log.warning("control socket: refused pid %d uid %d: %s", pid, uid, reason)
            with contextlib.suppress(OSError):
                sock.send(_encode({"ok": False, "error": reason}))
            sock.close()
            return
        self._sel.register(sock, selectors.EVENT_READ, _Client(sock))

    def _read(self, client: _Client) -> None:
        data = client.sock.recv(65536)
        if not data:
            self._drop(client)
            return
        buf = client.inbuf
        buf += data
        while True:
            newline = buf.find(b"\n")
            if newline < 0:
                if len(buf) > self.max_request:
                    if not client.discarding:
                        self._reply(client, self._error(f"request longer than {self.max_request} bytes"))
                    client.discarding = True
                    buf.clear()
                break
            line = bytes(buf[:newline])
            del buf[:newline + 1]
            if client.discarding:
                client.discarding = False
                continue
            self._reply(client, self._handle_line(line))
        self._flush(client)

    def _handle_line(self, line: bytes) -> dict[str, Any]:
        self.requests += 1
        if len(line) > self.max_request:
            return self._error(f"request longer than {self.max_request} bytes")
        try:
            obj = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            return self._error(f"expected one JSON object per line: {exc}")
        try:
            reply = self.handler(obj)
        except Exception as exc:  # a handler bug must not take the socket down
            log.exception("control socket: request failed")
            return self._error(f"internal error: {type(exc).__name__}: {exc}")
        if not reply.get("ok"):
            self.errors += 1
        return reply

    def _error(self, text: str) -> dict[str, Any]:
        self.errors += 1
        return {"ok": False, "error": text}

    def _reply(self, client: _Client, reply: dict[str, Any]) -> None:
        client.outbuf += _encode(reply)

    def _flush(self, client: _Client) -> None:
        if client.outbuf:
            sent = client.sock.send(client.outbuf)
            del client.outbuf[:sent]
        if len(client.outbuf) > MAX_OUTPUT:
            self._drop(client)
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbuf else 0)
        self._sel.modify(client.sock, events, client)

    def _drop(self, client: _Client) -> None:
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(client.sock)
        client.sock.close()


def _encode(reply: dict[str, Any]) -> bytes:
    return (json.dumps(reply, separators=(",", ":")) + "\n").encode()
