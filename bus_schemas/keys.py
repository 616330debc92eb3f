"""Every Zenoh key expression of gridmpc, built in one place.

All keys of a run live under ``gridmpc/<run>/``. Run ids, areas, PMU ids and process ids must be
1-64 characters of ``[A-Za-z0-9_-]`` (ValueError otherwise), so no caller can inject ``/``, ``*``,
``$``, ``#`` or ``?``. Wildcards are produced only by the ``*_all`` methods, :meth:`Keys.pmu_tree`
and :meth:`Keys.everything`.

========================================  =========================================
key                                       message
========================================  =========================================
gridmpc/<run>/pmu/<area>/<pmu>            PMUFrame        one PMU -> wams
gridmpc/<run>/pmub/<area>                 PMUBatch        plant -> wams (an area's frames of one instant)
gridmpc/<run>/pdc/<area>                  MeasurementSet  wams -> area controller
gridmpc/<run>/state/<area>                AreaState       plant -> wams (raw snapshot)
gridmpc/<run>/dstate/<area>               AreaState       wams -> area controller (delayed)
gridmpc/<run>/ctrl/<area>                 ControlCommand  controller -> wams
gridmpc/<run>/act/<area>                  Delivery        wams -> plant (delayed, or lost)
gridmpc/<run>/trace                       Trace           plant -> recorder
gridmpc/<run>/est/<area>                  Trace           area controller -> recorder (own-state estimates)
gridmpc/<run>/tie/<area>                  MeasurementSet  wams -> neighbour controllers
gridmpc/<run>/clock                       ClockTick       launcher -> all
gridmpc/<run>/fault                       FaultCommand    injector -> plant, wams
gridmpc/<run>/fault_ack                   FaultAck        plant, wams -> injector
gridmpc/<run>/status/<process>            Status          every process -> launcher
gridmpc/<run>/alive/<process>             Presence        every process (signed claim, next to its
                                                          liveliness token of the same key)
gridmpc/<run>/op                          OperatorCommand operator -> plant (guard re-arm)
========================================  =========================================
"""
from __future__ import annotations

import re
from typing import NamedTuple

from .messages import (AreaState, ClockTick, ControlCommand, Delivery, FaultAck, FaultCommand,
                       MeasurementSet, Message, OperatorCommand, PMUBatch, PMUFrame, Presence, Status, Trace)

__all__ = ["Keys", "ParsedKey", "KEY_MESSAGES", "ROOT", "check_name"]

ROOT = "gridmpc"
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")

#: key kind -> message type published on it (on alive/<process> also the liveliness token, no payload)
KEY_MESSAGES: dict[str, type[Message] | None] = {
    "pmu": PMUFrame, "pmub": PMUBatch, "pdc": MeasurementSet, "state": AreaState, "dstate": AreaState, "ctrl": ControlCommand,
    "act": Delivery, "tie": MeasurementSet, "clock": ClockTick, "fault": FaultCommand,
    "fault_ack": FaultAck, "status": Status, "alive": Presence, "trace": Trace,
    "op": OperatorCommand, "est": Trace,
}
# kind -> number of name segments after it (pmu: area and pmu; clock: none)
_ARITY = {"pmu": 2, "pmub": 1, "pdc": 1, "state": 1, "dstate": 1, "ctrl": 1, "act": 1, "tie": 1, "clock": 0, "fault": 0,
          "fault_ack": 0, "status": 1, "alive": 1, "trace": 0, "op": 0, "est": 1}
_AREA_KINDS = {"pmu", "pmub", "pdc", "state", "dstate", "ctrl", "act", "tie", "est"}


def check_name(label: str, v: object) -> str:
    """Return v if it is a valid key segment (1-64 chars of [A-Za-z0-9_-]), else ValueError."""
    if not isinstance(v, str) or not _NAME.fullmatch(v):
        raise ValueError(f"{label} must be 1-64 characters of [A-Za-z0-9_-], got {v!r}")
    return v


class ParsedKey(NamedTuple):
    """A concrete key split into its parts. ``area`` is set for per-area keys; ``name`` is the
    PMU id (pmu keys) or the process id (status, alive keys)."""
    kind: str
    area: str | None = None
    name: str | None = None


class Keys:
    """Key expressions of one run: ``Keys("run42").pmu("A1", "B1") -> "gridmpc/run42/pmu/A1/B1"``."""

    __slots__ = ("run", "prefix")

    def __init__(self, run: str):
        self.run = check_name("run id", run)
        self.prefix = f"{ROOT}/{run}"

    def __repr__(self) -> str:
        return f"Keys({self.run!r})"

    def _key(self, kind: str, *names: tuple[str, str]) -> str:
        return "/".join([self.prefix, kind] + [check_name(label, v) for label, v in names])

    def _wild(self, label: str, v: str) -> str:
        return "*" if v == "*" else check_name(label, v)

    # ------------------------------------------------------------ measurements
    def pmu(self, area: str, pmu_id: str) -> str:
        """PMUFrame of one PMU: gridmpc/<run>/pmu/<area>/<pmu>."""
        return self._key("pmu", ("area", area), ("pmu id", pmu_id))

    def pmu_all(self, area: str = "*") -> str:
        """All PMUs of one area (or, with "*", of every area): gridmpc/<run>/pmu/<area>/*."""
        return f"{self.prefix}/pmu/{self._wild('area', area)}/*"

    def pmu_tree(self) -> str:
        """Every PMU key of the run: gridmpc/<run>/pmu/**."""
        return f"{self.prefix}/pmu/**"

    def pmub(self, area: str) -> str:
        """PMUBatch of one area (its frames of one reporting instant): gridmpc/<run>/pmub/<area>."""
        return self._key("pmub", ("area", area))

    def pmub_all(self) -> str:
        return f"{self.prefix}/pmub/*"

    def pdc(self, area: str) -> str:
        """MeasurementSet of one area (WAMS PDC output): gridmpc/<run>/pdc/<area>."""
        return self._key("pdc", ("area", area))

    def state(self, area: str) -> str:
        """AreaState of one area as the plant publishes it (to the WAMS): gridmpc/<run>/state/<area>."""
        return self._key("state", ("area", area))

    def dstate(self, area: str) -> str:
        """AreaState delivered by the WAMS to the area controller: gridmpc/<run>/dstate/<area>."""
        return self._key("dstate", ("area", area))

    def tie(self, area: str) -> str:
        """Tie-line flows of one area for scheme coord2 (MeasurementSet): gridmpc/<run>/tie/<area>."""
        return self._key("tie", ("area", area))

    # ------------------------------------------------------------ control
    def ctrl(self, area: str) -> str:
        """ControlCommand of one area, controller -> WAMS: gridmpc/<run>/ctrl/<area>."""
        return self._key("ctrl", ("area", area))

    def act(self, area: str) -> str:
        """Delivery of a command (or its loss) by the WAMS to the plant: gridmpc/<run>/act/<area>."""
        return self._key("act", ("area", area))

    def trace(self) -> str:
        """Time-series rows, plant -> recorder: gridmpc/<run>/trace."""
        return f"{self.prefix}/trace"

    def est(self, area: str) -> str:
        """An area controller's own-state estimates (Trace: t, delta_G<i>, omega_G<i> of its units at
        its reporting instants), controller -> recorder: gridmpc/<run>/est/<area>."""
        return self._key("est", ("area", area))

    # ------------------------------------------------------------ run control
    def clock(self) -> str:
        """ClockTick of the lockstep clock: gridmpc/<run>/clock."""
        return f"{self.prefix}/clock"

    def fault(self) -> str:
        """FaultCommand from the injector: gridmpc/<run>/fault."""
        return f"{self.prefix}/fault"

    def fault_ack(self) -> str:
        """FaultAck answering a FaultCommand: gridmpc/<run>/fault_ack."""
        return f"{self.prefix}/fault_ack"

    def status(self, process: str) -> str:
        """Status heartbeat of one process: gridmpc/<run>/status/<process>."""
        return self._key("status", ("process", process))

    def alive(self, process: str) -> str:
        """Liveliness token and signed Presence of one process: gridmpc/<run>/alive/<process>."""
        return self._key("alive", ("process", process))

    def op(self) -> str:
        """OperatorCommand to the plant (guard re-arm): gridmpc/<run>/op."""
        return f"{self.prefix}/op"

    # ------------------------------------------------------------ wildcards
    def pdc_all(self) -> str:
        return f"{self.prefix}/pdc/*"

    def state_all(self) -> str:
        return f"{self.prefix}/state/*"

    def tie_all(self) -> str:
        return f"{self.prefix}/tie/*"

    def ctrl_all(self) -> str:
        return f"{self.prefix}/ctrl/*"

    def est_all(self) -> str:
        return f"{self.prefix}/est/*"

    def act_all(self) -> str:
        return f"{self.prefix}/act/*"

    def status_all(self) -> str:
        return f"{self.prefix}/status/*"

    def alive_all(self) -> str:
        """All liveliness tokens of the run: gridmpc/<run>/alive/*."""
        return f"{self.prefix}/alive/*"

    def everything(self) -> str:
        """Every key of the run (recorder): gridmpc/<run>/**."""
        return f"{self.prefix}/**"

    # ------------------------------------------------------------ parsing
    def parse(self, key: object) -> ParsedKey | None:
        """Split a concrete key of this run; None if it is not one (other run, wildcard, bad
        segment, unknown kind, wrong number of segments)."""
        if not isinstance(key, str):
            return None
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != ROOT or parts[1] != self.run:
            return None
        kind, names = parts[2], parts[3:]
        if _ARITY.get(kind) != len(names) or not all(_NAME.fullmatch(n) for n in names):
            return None
        if kind == "pmu":
            return ParsedKey(kind, names[0], names[1])
        if kind in _AREA_KINDS:
            return ParsedKey(kind, names[0])
        return ParsedKey(kind, None, names[0] if names else None)

    def _area_of(self, kind: str, key: object) -> str | None:
        p = self.parse(key)
        return p.area if p is not None and p.kind == kind else None

    def parse_pmu(self, key: object) -> tuple[str, str] | None:
        """(area, pmu id) of a concrete PMU key, else None."""
        p = self.parse(key)
        return (p.area, p.name) if p is not None and p.kind == "pmu" else None

    def parse_pmub(self, key: object) -> str | None:
        """Area of a pmub key, else None."""
        return self._area_of("pmub", key)

    def parse_pdc(self, key: object) -> str | None:
        """Area of a pdc key, else None."""
        return self._area_of("pdc", key)

    def parse_state(self, key: object) -> str | None:
        return self._area_of("state", key)

    def parse_tie(self, key: object) -> str | None:
        return self._area_of("tie", key)

    def parse_ctrl(self, key: object) -> str | None:
        return self._area_of("ctrl", key)

    def parse_act(self, key: object) -> str | None:
        return self._area_of("act", key)

    def parse_status(self, key: object) -> str | None:
        """Process id of a status key, else None."""
        p = self.parse(key)
        return p.name if p is not None and p.kind == "status" else None

    def parse_alive(self, key: object) -> str | None:
        """Process id of a liveliness key, else None."""
        p = self.parse(key)
        return p.name if p is not None and p.kind == "alive" else None

    @staticmethod
    def message_type(kind: str) -> type[Message] | None:
        """Message class published on keys of this kind (KeyError for an unknown kind)."""
        return KEY_MESSAGES[kind]
