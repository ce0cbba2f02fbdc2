"""Feedback tracking: decode received frames, reject corrupt and stale ones, keep the latest state per axis.

Rules (firmware_protocol/README.md): a frame that fails to decode as malformed (CRC, length, frame type,
value) is counted per reason and dropped; foreign ids are counted and ignored; Feedback and Heartbeat are
accepted only when their rolling counter is FRESH per (kind, node); a Version frame or a BOOTING heartbeat
means the node rebooted, so its counter checks restart. Age is judged by the caller against the receipt
time (monotonic s) stored here. Joint angles are calibrated: ``lambda_i = sign_i (encoder_i - offset_i)``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import can
import numpy as np

import firmware_protocol as fp

from .config import AxisConfig


class AxisFeedback:
    """The latest accepted data of one axis. Times are ``time.monotonic()`` receipt times (s)."""

    __slots__ = ("faults", "flags", "index", "last_encoder", "name", "node", "offset", "protocol_ok", "sign",
                 "state", "t_feedback", "t_heartbeat", "t_moved", "velocity")

    def __init__(self, index: int, config: AxisConfig) -> None:
        self.index, self.name, self.node = index, config.name, config.node
        self.sign, self.offset = config.sign, config.offset
        self.t_feedback = self.t_heartbeat = self.t_moved = -math.inf
        self.last_encoder = math.nan
        self.velocity = 0.0  # rad/s of lambda_i
        self.state: fp.AxisState | None = None
        self.faults = fp.Fault.NONE
        self.flags = fp.Flag(0)
        self.protocol_ok: bool | None = None  # None until a Version frame is seen


class FeedbackTracker:
    """Consumes frames (:meth:`handle`) and holds ``lam`` = [theta, phi, psi] (rad, calibrated) in place."""

    def __init__(self, axes: Sequence[AxisConfig]) -> None:
        self.axes = [AxisFeedback(i, a) for i, a in enumerate(axes)]
        self.by_node = {a.node: a for a in self.axes}
        self.lam = np.zeros(len(self.axes))
        self.check = fp.CounterCheck()
        self.rx_frames = 0
        self.feedback_frames = 0
        self.foreign = 0
        self.repeated = 0
        self.stale = 0
        self.malformed: Counter[str] = Counter()
        self.last_malformed = ""

    def handle(self, frame: can.Message, now: float) -> bool:
        """Process one received frame at ``now``; True iff it was an accepted Feedback. Never raises."""
        self.rx_frames += 1
        try:
            msg = fp.decode(frame)
        except fp.DecodeError as err:
            if err.malformed:
                self.malformed[err.reason.name] += 1
                self.last_malformed = f"0x{frame.arbitration_id:03X}: {err}"
            else:
                self.foreign += 1
            return False
        axis = self.by_node.get(getattr(msg, "node", -1))
        if axis is None:
            self.foreign += 1  # another node, or a host frame (ours echoed, another host's)
            return False
        if isinstance(msg, fp.Feedback):
            if not self._fresh(fp.Kind.FEEDBACK, msg.node, msg.counter):
                return False
            encoder = msg.angle
            if encoder != axis.last_encoder:
                axis.last_encoder, axis.t_moved = encoder, now
            self.lam[axis.index] = axis.sign * (encoder - axis.offset)
            axis.velocity = axis.sign * msg.velocity
            axis.t_feedback = now
            self.feedback_frames += 1
            return True
        if isinstance(msg, fp.Heartbeat):
            if msg.state is fp.AxisState.BOOTING:
                self._rebooted(msg.node)
            if self._fresh(fp.Kind.HEARTBEAT, msg.node, msg.counter):
                axis.state, axis.faults, axis.flags, axis.t_heartbeat = msg.state, msg.faults, msg.flags, now
        elif isinstance(msg, fp.Version):
            self._rebooted(msg.node)
            axis.protocol_ok = msg.protocol_hash == fp.PROTOCOL_HASH and msg.protocol_version == fp.PROTOCOL_VERSION
        return False

    def _fresh(self, kind: fp.Kind, node: int, counter: int) -> bool:
        verdict = self.check.check((kind, node), counter)
        if verdict is fp.Freshness.FRESH:
            return True
        if verdict is fp.Freshness.REPEATED:
            self.repeated += 1
        else:
            self.stale += 1
        return False

    def _rebooted(self, node: int) -> None:
        self.check.reset((fp.Kind.FEEDBACK, node))
        self.check.reset((fp.Kind.HEARTBEAT, node))

    def stale_axes(self, now: float, feedback_timeout: float, heartbeat_timeout: float) -> list[str]:
        """Descriptions of the axes whose feedback or heartbeat is older than its timeout (empty: all valid)."""
        out = []
        for a in self.axes:
            if now - a.t_feedback > feedback_timeout:
                out.append(f"{a.name}: no valid feedback for {_age(now - a.t_feedback)}")
            elif now - a.t_heartbeat > heartbeat_timeout:
                out.append(f"{a.name}: no valid heartbeat for {_age(now - a.t_heartbeat)}")
        return out

    def frame_stats(self) -> dict[str, object]:
        """Counters for the status reply."""
        return {"rx_frames": self.rx_frames, "feedback_frames": self.feedback_frames, "foreign": self.foreign,
                "repeated": self.repeated, "stale": self.stale, "malformed": dict(self.malformed),
                "last_malformed": self.last_malformed}


def _age(seconds: float) -> str:
    return "ever" if math.isinf(seconds) else f"{seconds:.3f} s"
