"""``--record FILE.log``: every frame the daemon receives and sends, written by python-can's logger.

The loop only enqueues (one ``SimpleQueue.put`` per frame); a writer thread owns the ``can.Logger``. The
``.log`` format (candump -L) is read by ``cantools decode firmware_protocol/gimbal.dbc < FILE.log`` and by
``can.LogReader``.
"""

from __future__ import annotations

import queue
import threading
import time

import can

_STOP = object()


class Recorder:
    """Writes frames to ``path`` (any format ``can.Logger`` knows by its suffix; ``.log`` recommended)."""

    def __init__(self, path: str) -> None:
        self._writer = can.Logger(path)
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def received(self, frame: can.Message) -> None:
        """Record a received frame (its own timestamp is kept)."""
        self._queue.put(frame)

    def sent(self, frame: can.Message) -> None:
        """Record a frame just sent (stamped now, marked tx)."""
        frame.timestamp = time.time()
        frame.is_rx = False
        self._queue.put(frame)

    def close(self) -> None:
        """Flush everything queued so far and close the file."""
        self._queue.put(_STOP)
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while (item := self._queue.get()) is not _STOP:
            self._writer.on_message_received(item)  # type: ignore[arg-type]
        self._writer.stop()
