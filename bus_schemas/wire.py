"""Low-level wire format: msgpack with size limits, and the compact float64 array encoding.

An array travels as the map ``{"dt": "<f8", "sh": [n], "b": <n*8 raw bytes>}`` (little-endian
IEEE-754 doubles), never as a msgpack list. Only dtype ``"<f8"`` and a 1-D shape matching the byte
length are accepted; decoding returns a writeable copy.
"""
from __future__ import annotations

import msgpack
import numpy as np

from ._check import MAX_ARRAY_LEN, MAX_ITEMS, MAX_STR_LEN, INT_MAX
from .errors import SchemaError

__all__ = ["MAX_MESSAGE_BYTES", "MAX_ARRAY_LEN", "encode_array", "decode_array", "packb", "unpackb"]

MAX_MESSAGE_BYTES = 1 << 20   # default limit on one encoded message [bytes]
_ARRAY_KEYS = {"dt", "sh", "b"}


def encode_array(a: np.ndarray) -> dict:
    """Wire form of a 1-D float64 array."""
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dt": "<f8", "sh": [int(a.shape[0])], "b": a.tobytes()}


def decode_array(where: str, obj) -> np.ndarray:
    """Inverse of :func:`encode_array`; a writeable 1-D float64 array. Finiteness is checked by
    the message class, not here."""
    if not isinstance(obj, dict):
        raise SchemaError(f"{where}: an array must be encoded as a map {{dt, sh, b}}, got {type(obj).__name__}",
                          code="array", field=where)
    if set(obj) != _ARRAY_KEYS:
        keys = sorted(map(str, obj))
        raise SchemaError(f"{where}: array map must have keys dt, sh, b; got {keys}", code="array", field=where)
    dt, sh, b = obj["dt"], obj["sh"], obj["b"]
    if not isinstance(dt, str) or dt != "<f8":
        raise SchemaError(f"{where}: array dtype must be '<f8', got {str(dt)[:20]!r}", code="array", field=where)
    if (not isinstance(sh, list) or len(sh) != 1 or not isinstance(sh[0], int) or isinstance(sh[0], bool)
            or not 0 <= sh[0] <= INT_MAX):
        raise SchemaError(f"{where}: array shape must be [n] with n >= 0, got {str(sh)[:40]}",
                          code="array", field=where)
    n = sh[0]
    if n > MAX_ARRAY_LEN:
        raise SchemaError(f"{where}: {n} elements, more than {MAX_ARRAY_LEN}", code="size", field=where)
    if not isinstance(b, bytes):
        raise SchemaError(f"{where}: array data must be msgpack bin, got {type(b).__name__}",
                          code="array", field=where)
    if len(b) != 8 * n:
        raise SchemaError(f"{where}: shape [{n}] needs {8 * n} bytes, got {len(b)}", code="array", field=where)
    return np.frombuffer(b, dtype="<f8").copy()


def packb(obj) -> bytes:
    """msgpack-encode a message map (bin type for bytes; floats as float64)."""
    return msgpack.packb(obj, use_bin_type=True)


def unpackb(raw, max_bytes: int = MAX_MESSAGE_BYTES):
    """msgpack-decode with strict limits; any failure is a SchemaError (code 'format' or 'size')."""
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise SchemaError(f"message must be bytes, got {type(raw).__name__}", code="type")
    n = raw.nbytes if isinstance(raw, memoryview) else len(raw)
    if n > max_bytes:
        raise SchemaError(f"message of {n} bytes exceeds the limit of {max_bytes} bytes", code="size")
    try:
        return msgpack.unpackb(
            raw, raw=False, use_list=True, strict_map_key=True, timestamp=0,
            max_str_len=MAX_STR_LEN * 4, max_bin_len=8 * MAX_ARRAY_LEN,
            max_array_len=max(MAX_ARRAY_LEN, MAX_ITEMS), max_map_len=MAX_ITEMS, max_ext_len=0)
    except Exception as e:  # FormatError, ExtraData, StackError, UnicodeDecodeError, ValueError ...
        text = str(e)[:120]
        code = "size" if "exceeds max_" in text and "ext" not in text else "format"
        what = "a string, bin, list or map is too large" if code == "size" else "not a valid msgpack message"
        raise SchemaError(f"{what}: {type(e).__name__}: {text}", code=code) from None
