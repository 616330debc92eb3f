"""Decoding: bytes -> validated message. Encoding is :meth:`Message.pack`.

:func:`decode` raises only :class:`~bus_schemas.errors.SchemaError` for any input bytes; a
receiver catches it, drops the message and counts ``err.code``.
"""
from __future__ import annotations

from .errors import SchemaError
from .messages import MESSAGE_TYPES, Message
from .registry import Registry
from .wire import MAX_MESSAGE_BYTES, unpackb

__all__ = ["decode"]


def _expected_types(expected) -> tuple[type, ...] | None:
    if expected is None:
        return None
    types = expected if isinstance(expected, tuple) else (expected,)
    if not types or not all(isinstance(t, type) and issubclass(t, Message) for t in types):
        raise TypeError("decode: expected must be a Message subclass or a tuple of them")
    return types


def decode(raw: bytes, expected: type[Message] | tuple[type[Message], ...] | None = None,
           known: Registry | None = None, *, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """Decode and validate one message.

    ``expected``: the class (or classes) the caller accepts, else SchemaError code 'expected'.
    ``known``: reject ids the registry does not know (code 'unknown').
    ``max_bytes``: reject larger raw input (code 'size'), default 1 MiB.
    Bad arguments other than ``raw`` are programming errors and raise TypeError."""
    types = _expected_types(expected)
    if known is not None and not isinstance(known, Registry):
        raise TypeError("decode: known must be a Registry or None")
    try:
        obj = unpackb(raw, max_bytes)
        if not isinstance(obj, dict):
            raise SchemaError(f"a message must be a msgpack map, got {type(obj).__name__}", code="format")
        tag = obj.get("T")
        if tag is None:
            raise SchemaError("missing type tag 'T'", code="tag")
        cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
        if cls is None:
            raise SchemaError(f"unknown message type tag {str(tag)[:40]!r}", code="tag")
        if types is not None and not issubclass(cls, types):
            names = ", ".join(t.__name__ for t in types)
            raise SchemaError(f"got a {cls.__name__}, expected {names}", code="expected")
        msg = cls.from_wire(obj)
        if known is not None:
            known.check(msg)
        return msg
    except SchemaError:
        raise
    except Exception as e:  # a decoder bug: still honour the contract, but make it visible
        raise SchemaError(f"internal decoder error: {type(e).__name__}: {str(e)[:200]}",
                          code="internal") from e
