"""The Status message every process of a distributed run publishes on ``status/<process>``: its
state, its counters (with the bus session's own) and an optional note."""
from __future__ import annotations

import time

from bus_schemas import Status


def publish_status(bus, process: str, t: float, state: str, counters: dict | None = None, note: str = "") -> None:
    """Publish process ``process``'s Status at simulation time ``t`` [s]; counters are sent as ints."""
    c = {k: int(v) for k, v in (counters or {}).items()}
    bus.publish(bus.keys.status(process), Status(sender=process, seq=bus.next_seq(), t_meas=t, t_send=time.time(),
                                                 process=process, state=state, counters=c, note=note))
