"""Bus messages of gridmpc: typed, validated, msgpack-encoded; and every Zenoh key expression.

    from bus_schemas import Keys, PMUFrame, decode, SchemaError
    raw = frame.pack()                      # publisher
    msg = decode(raw, expected=PMUFrame)    # subscriber; SchemaError -> drop and count

Pure encoding and validation (numpy, msgpack); no Zenoh here. See bus_schemas/README.md.
"""
from .codec import decode
from .errors import ERROR_CODES, SchemaError
from .keys import KEY_MESSAGES, Keys, ParsedKey, check_name
from .messages import (CLOCK_PHASES, CONTROL_MODES, FLAG_INVALID, FLAG_MASK, FLAG_STALE,
                       FLAG_UNLOCKED, MESSAGE_TYPES, OPERATOR_ACTIONS, PROCESS_STATES, TIME_TOL, AreaState,
                       ClockTick, ControlCommand, Delivery, FaultAck, FaultCommand, MeasurementSet, Message,
                       OperatorCommand, PMUBatch, PMUFrame, Presence, Status, Trace, layout_hash)
from .registry import Registry
from .wire import MAX_ARRAY_LEN, MAX_MESSAGE_BYTES

__all__ = [
    "Message", "PMUFrame", "PMUBatch", "MeasurementSet", "AreaState", "ControlCommand", "ClockTick",
    "FaultCommand", "Status", "FaultAck", "Delivery", "Trace", "Presence", "OperatorCommand", "MESSAGE_TYPES",
    "layout_hash", "OPERATOR_ACTIONS", "decode", "Registry", "SchemaError", "ERROR_CODES",
    "Keys", "ParsedKey", "KEY_MESSAGES", "check_name",
    "FLAG_INVALID", "FLAG_STALE", "FLAG_UNLOCKED", "FLAG_MASK",
    "CONTROL_MODES", "CLOCK_PHASES", "PROCESS_STATES", "TIME_TOL",
    "MAX_MESSAGE_BYTES", "MAX_ARRAY_LEN",
]
