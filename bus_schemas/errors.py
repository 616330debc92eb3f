"""The one exception of the bus_schemas package.

Every message that cannot be built or decoded raises :class:`SchemaError`, whatever the cause
(bad bytes, bad type, bad range, NaN, unknown id...). Receivers catch it, drop the message and
count it; ``code`` gives a stable, machine-readable reason for the counter.
"""
from __future__ import annotations

__all__ = ["SchemaError", "ERROR_CODES"]

#: Values of :attr:`SchemaError.code` (stable, safe to use as counter names).
ERROR_CODES = (
    "format",    # not msgpack, not a map, trailing bytes, ext types, nesting too deep
    "size",      # raw message, array, string or list longer than the limits
    "tag",       # missing or unknown message type tag
    "version",   # missing or different schema version
    "fields",    # missing or extra fields
    "type",      # wrong Python/msgpack type for a field (bool is not an int)
    "array",     # array encoding: dtype other than '<f8', shape, byte length
    "shape",     # lengths that must agree do not (p/q vs line_ids, u vs input_names)
    "nan",       # a NaN in a scalar or an array (a bad measurement)
    "nonfinite", # +-inf in a scalar or an array
    "range",     # a value outside its allowed range or set of choices
    "name",      # an id that is not [A-Za-z0-9_-]{1,64} or a malformed line id / layout
    "consistency",  # fields that contradict each other (complete vs missing, mode zero with u != 0)
    "unknown",   # an area, PMU, sender or input name not in the Registry given to decode
    "expected",  # a valid message of another type than the one the caller expected
    "internal",  # a bug in the decoder (should never happen; a test checks it)
)


class SchemaError(ValueError):
    """A message is malformed or invalid.

    ``code`` is one of :data:`ERROR_CODES`; ``field`` names the offending field as
    ``"Class.field"`` when known, else None. ``str(err)`` is a human-readable message.
    """

    def __init__(self, message: str, *, code: str = "format", field: str | None = None):
        super().__init__(message)
        self.code = code
        self.field = field
