"""Rolling counter freshness rules and the CRC-8/SAE-J1850."""

from __future__ import annotations

import firmware_protocol as fp
from firmware_protocol.crc import crc8, frame_crc


def test_crc8_sae_j1850_check_value_and_frame_crc_covers_the_id() -> None:
    assert crc8(b"123456789") == 0x4B
    assert frame_crc(0x123, b"abc") == crc8(b"\x23\x01abc")
    assert frame_crc(0x021, b"abc") != frame_crc(0x022, b"abc")


def test_freshness_window() -> None:
    assert fp.freshness(None, 200) is fp.Freshness.FRESH
    assert fp.freshness(10, 10) is fp.Freshness.REPEATED
    assert fp.freshness(10, 11) is fp.Freshness.FRESH
    assert fp.freshness(250, 3) is fp.Freshness.FRESH  # wraps
    assert fp.freshness(10, 10 + 127) is fp.Freshness.FRESH
    assert fp.freshness(10, 10 + 128) is fp.Freshness.STALE
    assert fp.freshness(10, 9) is fp.Freshness.STALE


def test_rolling_counter_and_check() -> None:
    tx = fp.RollingCounter(254)
    assert [tx.next() for _ in range(4)] == [254, 255, 0, 1]
    rx = fp.CounterCheck()
    assert rx.check("a", 5) is fp.Freshness.FRESH
    assert rx.check("a", 5) is fp.Freshness.REPEATED
    assert rx.check("a", 3) is fp.Freshness.STALE
    assert rx.check("a", 6) is fp.Freshness.FRESH  # a stale frame did not move the reference
    assert rx.check("b", 3) is fp.Freshness.FRESH  # keys are independent
    rx.reset("a")
    assert rx.check("a", 1) is fp.Freshness.FRESH
    rx.reset()
    assert rx.check("b", 3) is fp.Freshness.FRESH
