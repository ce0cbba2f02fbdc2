"""Rolling 8-bit counters: one per arbitration id and sender, +1 mod 256 per frame.

Freshness of a received counter ``c`` after the last accepted ``last`` (``d = (c - last) mod 256``):
``d == 0`` REPEATED, ``1 <= d <= 127`` FRESH (up to 126 frames may have been lost), ``d >= 128`` STALE
(older than the last accepted frame). Receivers accept only FRESH frames of cyclic streams and call
``reset`` when the stream restarts (the firmware does on Enable; a host should on a Booting heartbeat).
"""

from __future__ import annotations

from collections.abc import Hashable
from enum import Enum

COUNTER_MODULUS = 256
FRESH_WINDOW = 127


class Freshness(str, Enum):
    FRESH = "fresh"
    REPEATED = "repeated"
    STALE = "stale"


def freshness(last: int | None, counter: int) -> Freshness:
    """Freshness of ``counter`` after the last accepted ``last`` (None: nothing accepted yet -> FRESH)."""
    if last is None:
        return Freshness.FRESH
    delta = (counter - last) % COUNTER_MODULUS
    if delta == 0:
        return Freshness.REPEATED
    return Freshness.FRESH if delta <= FRESH_WINDOW else Freshness.STALE


class RollingCounter:
    """Sender side: ``next()`` returns 0, 1, ..., 255, 0, ..."""

    def __init__(self, start: int = 0) -> None:
        self._value = start % COUNTER_MODULUS

    def next(self) -> int:
        value = self._value
        self._value = (value + 1) % COUNTER_MODULUS
        return value


class CounterCheck:
    """Receiver side: remembers the last accepted counter per key (e.g. arbitration id)."""

    def __init__(self) -> None:
        self._last: dict[Hashable, int] = {}

    def check(self, key: Hashable, counter: int) -> Freshness:
        """Classify ``counter`` for ``key`` and remember it if FRESH."""
        verdict = freshness(self._last.get(key), counter)
        if verdict is Freshness.FRESH:
            self._last[key] = counter
        return verdict

    def reset(self, key: Hashable | None = None) -> None:
        """Forget ``key`` (or every key): its next counter is FRESH whatever it is."""
        if key is None:
            self._last.clear()
        else:
            self._last.pop(key, None)
