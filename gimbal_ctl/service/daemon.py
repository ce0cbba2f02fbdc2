"""``gimbal-ctl serve``: wires config, bus, loop, control socket, recorder, sd_notify and signals.

Signals: SIGTERM/SIGINT stop the loop at the end of its cycle (zero commanded, every axis disabled, exit 0);
SIGHUP reloads the configuration file in a helper thread: a valid file whose bus, axes and control sections
are unchanged is applied at a cycle boundary (controller, limits, timeouts, loop rate); anything else is
refused with one log line saying why, and the old configuration stays. Exit codes: 0 after a stop, 2 for
a configuration or control-socket error.
"""

from __future__ import annotations

import gc
import logging
import signal
import sys
import threading
from typing import Any

from .bus import BusAdapter
from .config import Config, ConfigError, load_config
from .logs import setup_logging
from .loop import ControlLoop
from .recorder import Recorder
from .requests import Pending, Reload, RequestError, parse_request
from .sdnotify import Notifier
from .server import ControlServer, ControlSocketError

log = logging.getLogger("gimbal_ctl.daemon")
REPLY_TIMEOUT = 2.0  # s the socket thread waits for the loop to act on a request


class Api:
    """The control-socket request handler: validate, then answer status or queue the request to the loop.
    ``server`` (set once it exists) adds its own counters to the status."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.server: ControlServer | None = None

    def __call__(self, obj: Any) -> dict[str, Any]:
        try:
            request = parse_request(obj, self.loop.config.loop.period)
        except RequestError as exc:
            return {"ok": False, "error": str(exc)}
        if request == "status":
            status = self.loop.status()
            if self.server is not None:
                status["control_socket"] = self.server.stats()
            return {"ok": True, "status": status}
        return submit(self.loop, request)  # type: ignore[arg-type]


def submit(loop: ControlLoop, request: Any) -> dict[str, Any]:
    """Queue ``request`` to the loop and wait for its reply."""
    pending = Pending(request)
    loop.requests.put(pending)
    if not pending.done.wait(REPLY_TIMEOUT):
        return {"ok": False, "error": f"the control loop did not answer within {REPLY_TIMEOUT:g} s"}
    return pending.reply or {"ok": False, "error": "no reply"}


class _Reloader:
    """SIGHUP: load the file off the loop thread, hand a valid config to the loop, log the outcome."""

    def __init__(self, path: str, loop: ControlLoop, notifier: Notifier) -> None:
        self.path, self.loop, self.notifier = path, loop, notifier
        self.wanted = threading.Event()
        threading.Thread(target=self._run, name="reloader", daemon=True).start()

    def _run(self) -> None:
        while True:
            self.wanted.wait()
            self.wanted.clear()
            try:
                config = load_config(self.path)
            except ConfigError as exc:
                log.error("reload refused: %s; keeping the running configuration", exc)
                continue
            self.notifier.reloading()
            reply = submit(self.loop, Reload(config))
            if reply.get("ok"):
                log.info("%s", reply["message"])
            else:
                log.error("%s; keeping the running configuration", reply["error"])
            self.notifier.ready()


def serve(config_path: str, record: str | None = None) -> int:
    """Run the daemon until SIGTERM/SIGINT. Returns the process exit code."""
    setup_logging()
    try:
        config: Config = load_config(config_path)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    try:
        recorder = Recorder(record) if record else None
    except (OSError, ValueError) as exc:  # unwritable path, or a suffix python-can has no writer for
        log.error("--record %s: cannot record there: %s (expected a writable FILE.log)", record, exc)
        return 2
    adapter = BusAdapter(config.bus, config.timeouts,
                         on_frame_sent=recorder.sent if recorder else None,
                         on_frame_received=recorder.received if recorder else None)
    notifier = Notifier.from_environment()
    loop = ControlLoop(config, adapter, notifier)
    api = Api(loop)
    try:
        server = ControlServer(config.control.socket, config.control.group, config.control.max_request_bytes, api)
    except ControlSocketError as exc:
        log.error("%s: %s", config.path, exc)
        return 2
    api.server = server
    reloader = _Reloader(config_path, loop, notifier)
    signal.signal(signal.SIGTERM, lambda *_: loop.request_stop())
    signal.signal(signal.SIGINT, lambda *_: loop.request_stop())
    signal.signal(signal.SIGHUP, lambda *_: reloader.wanted.set())
    sys.setswitchinterval(1e-4)  # the loop gets the GIL back promptly from the socket and bus threads
    gc.freeze()  # the start-up heap (numpy, scipy, cantools: ~60k objects) leaves the collector: no 10 ms pauses
    server.start()
    log.info("serving %s %s at %g Hz, nodes %s, config %s", config.bus.interface, config.bus.channel,
             config.loop.rate_hz, {a.name: a.node for a in config.axes}, config.path)
    try:
        loop.run()
    finally:
        server.close()
        adapter.close()
        if recorder is not None:
            recorder.close()
        notifier.close()
    return 0
