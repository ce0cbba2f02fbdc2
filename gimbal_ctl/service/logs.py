"""Logging for the daemon: one line per event on stderr, suited to journald.

Under systemd (``JOURNAL_STREAM``, ``INVOCATION_ID`` or ``NOTIFY_SOCKET`` set) lines carry no timestamp of
their own and start with the syslog priority prefix (``<3>`` error, ``<4>`` warning, ``<6>`` info, ``<7>``
debug) that journald turns into the entry's level; elsewhere they read ``TIME LEVEL logger: message``.
"""

from __future__ import annotations

import logging
import os
import sys

SYSTEMD_VARIABLES = ("JOURNAL_STREAM", "INVOCATION_ID", "NOTIFY_SOCKET")
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class JournalFormatter(logging.Formatter):
    """``<priority>logger: message``, with no timestamp (journald adds its own)."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record).replace("\n", " | ")  # one journal entry per event
        return f"<{_PRIORITY.get(record.levelno, 6)}>{text}"


def under_systemd() -> bool:
    """Whether the process was started by systemd."""
    return any(os.environ.get(v) for v in SYSTEMD_VARIABLES)


def setup_logging(level: int = logging.INFO) -> None:
    """Install the stderr handler on the root logger (idempotent)."""
    handler = logging.StreamHandler(sys.stderr)
    if under_systemd():
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
