"""Registry of the ids known in a run, used by :func:`bus_schemas.decode` to reject messages that
name an unknown area, PMU, sender or control input."""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from .errors import SchemaError
from .messages import ControlCommand, MeasurementSet, Message, PMUBatch, PMUFrame, Status

__all__ = ["Registry"]


def _idset(label: str, v: Iterable[str] | None) -> frozenset[str] | None:
    if v is None:
        return None
    if isinstance(v, (str, bytes)) or not isinstance(v, Iterable):
        raise TypeError(f"Registry.{label} must be an iterable of str (not a single str)")
    return frozenset(v)


@dataclass(frozen=True)
class Registry:
    """Known ids; a field left None is not checked.

    ``areas``: area ids ("A1", ...); ``pmus``: PMU ids; ``senders``: process ids (checked against
    every header ``sender`` and ``Status.process``); ``inputs``: area -> names of the inputs that
    area may command (a ControlCommand may name any subset, in any order)."""

    areas: frozenset[str] | None = None
    pmus: frozenset[str] | None = None
    senders: frozenset[str] | None = None
    inputs: Mapping[str, tuple[str, ...]] | None = None

    def __post_init__(self) -> None:
        for label in ("areas", "pmus", "senders"):
            object.__setattr__(self, label, _idset(label, getattr(self, label)))
        if self.inputs is not None:
            if not isinstance(self.inputs, Mapping):
                raise TypeError("Registry.inputs must map area -> sequence of input names")
            frozen = {}
            for a, names in self.inputs.items():
                if isinstance(names, (str, bytes)) or not isinstance(names, Iterable):
                    raise TypeError(f"Registry.inputs[{a!r}] must be a sequence of input names")
                frozen[a] = tuple(names)
            object.__setattr__(self, "inputs", MappingProxyType(frozen))

    @staticmethod
    def _unknown(msg: Message, fname: str, what: str, value) -> SchemaError:
        where = f"{type(msg).__name__}.{fname}"
        return SchemaError(f"{where}: unknown {what} {value!r}", code="unknown", field=where)

    def check(self, msg: Message) -> None:
        """Raise SchemaError (code 'unknown') if msg names an id this registry does not know."""
        if self.senders is not None:
            if msg.sender not in self.senders:
                raise self._unknown(msg, "sender", "sender", msg.sender)
            if isinstance(msg, Status) and msg.process not in self.senders:
                raise self._unknown(msg, "process", "process", msg.process)
        area = getattr(msg, "area", None)
        if area is not None and self.areas is not None and area not in self.areas:
            raise self._unknown(msg, "area", "area", area)
        if self.pmus is not None:
            if isinstance(msg, PMUFrame) and msg.pmu_id not in self.pmus:
                raise self._unknown(msg, "pmu_id", "PMU", msg.pmu_id)
            if isinstance(msg, MeasurementSet):
                bad = [p for p in msg.missing if p not in self.pmus]
                if bad:
                    raise self._unknown(msg, "missing", "PMU", bad[0])
        if isinstance(msg, (MeasurementSet, PMUBatch)):
            for f in msg.frames:
                self.check(f)
        if isinstance(msg, ControlCommand) and self.inputs is not None:
            allowed = self.inputs.get(msg.area)
            if allowed is None:
                raise self._unknown(msg, "area", "area (no inputs registered for it)", msg.area)
            bad = [n for n in msg.input_names if n not in allowed]
            if bad:
                raise self._unknown(msg, "input_names", f"input for area {msg.area}", bad[0])
