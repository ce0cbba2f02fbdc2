"""Our socketcand ASCII against python-can's own client parser and formatter."""

from __future__ import annotations

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from hypothesis import given
from hypothesis import strategies as st

from virtual_gimbal.socketcand_wire import format_frame, parse_send, split_commands

FRAMES = st.builds(
    lambda ext, ident, data: can.Message(arbitration_id=ident & (0x1FFFFFFF if ext else 0x7FF), data=data,
                                         is_extended_id=ext),
    st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
)


@given(FRAMES)
def test_python_can_client_parses_our_frames(frame: can.Message) -> None:
    parsed = convert_ascii_message_to_can_message(format_frame(frame, 1700000000.25).decode())
    assert parsed.arbitration_id == frame.arbitration_id
    assert parsed.is_extended_id == frame.is_extended_id
    assert bytes(parsed.data) == bytes(frame.data)
    assert parsed.timestamp == pytest.approx(1700000000.25)


@given(FRAMES)
def test_we_parse_python_can_client_sends(frame: can.Message) -> None:
    text = convert_can_message_to_ascii_message(frame)
    parsed = parse_send(text.strip("<> "))
    assert (parsed.arbitration_id, parsed.is_extended_id, bytes(parsed.data)) == (
        frame.arbitration_id, frame.is_extended_id, bytes(frame.data))


def test_empty_frame_keeps_the_space_before_the_bracket() -> None:
    line = format_frame(can.Message(arbitration_id=0x41, data=b"", is_extended_id=False), 5.0)
    assert line == b"< frame 041 5.000000  >"


def test_contiguous_data_and_bad_sends() -> None:
    assert bytes(parse_send("send 123 3 AABBCC").data) == b"\xaa\xbb\xcc"
    for bad in ("send 123 2 aa", "send 123 9 0 0 0 0 0 0 0 0 0", "send 800 0", "send zz 0", "send 123 1 100", "frame"):
        with pytest.raises(ValueError):
            parse_send(bad)


def test_split_commands_keeps_partial_and_drops_garbage() -> None:
    buf = bytearray(b"junk< open vcan0 >< rawmode >< send 12")
    assert split_commands(buf) == ["open vcan0", "rawmode"]
    assert buf == bytearray(b"< send 12")
    buf += b"3 0  >\xff\xfe"
    assert split_commands(buf) == ["send 123 0"]
    assert buf == bytearray()
    buf += b"<" + b"x" * 300
    assert split_commands(buf) == [] and buf == bytearray()
