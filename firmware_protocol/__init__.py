"""Wire protocol of the gimbal motor controllers (see README.md): the DBC ``gimbal.dbc`` and the typed
codec derived from it. Imports nothing else of the project."""

from firmware_protocol.codec import (
    DecodeError,
    DecodeFailure,
    decode,
    encode,
    encode_axis_command,
    encode_estop,
    encode_rate_command,
    encode_request,
    encode_set_joint_limits,
    encode_set_motion_limits,
    frame_counter,
    message_kind,
    set_counter,
)
from firmware_protocol.counter import CounterCheck, Freshness, RollingCounter, freshness
from firmware_protocol.layout import (
    BROADCAST_NODE,
    DATABASE,
    DBC_PATH,
    LAYOUTS,
    MAX_NODE,
    PROTOCOL_HASH,
    PROTOCOL_VERSION,
)
from firmware_protocol.messages import (
    AxisCommand,
    AxisState,
    Command,
    EStop,
    Fault,
    Feedback,
    Flag,
    Heartbeat,
    JointLimits,
    Kind,
    MotionLimits,
    ProtocolMessage,
    RateCommand,
    Request,
    SetJointLimits,
    SetMotionLimits,
    Version,
)

DEFAULT_NODES = {"pitch": 1, "roll": 2, "yaw": 3}

__all__ = [
    "BROADCAST_NODE", "DATABASE", "DBC_PATH", "DEFAULT_NODES", "LAYOUTS", "MAX_NODE", "PROTOCOL_HASH",
    "PROTOCOL_VERSION", "AxisCommand", "AxisState", "Command", "CounterCheck", "DecodeError", "DecodeFailure",
    "EStop", "Fault", "Feedback", "Flag", "Freshness", "Heartbeat", "JointLimits", "Kind", "MotionLimits",
    "ProtocolMessage", "RateCommand", "Request", "RollingCounter", "SetJointLimits", "SetMotionLimits",
    "Version", "decode", "encode", "encode_axis_command", "encode_estop", "encode_rate_command",
    "encode_request", "encode_set_joint_limits", "encode_set_motion_limits", "frame_counter", "freshness",
    "message_kind", "set_counter",
]
