"""A run the grid ended before its end time (:class:`plant.errors.RunStopped`): its exit code, its
one-line console message and its record in ``summary.json`` (``stopped``), the same for
``gridmpc simulate``, ``run``, ``compare`` and ``launch``.

Exit codes of the user commands: 0 ran to the end; 2 an input error (one ``error: ...`` line, before
any work); :data:`EXIT_GRID_STOP` (7) the grid stopped the run, a physical end (a loss of synchronism,
an island that cannot be simulated), the record up to the stop intact; :data:`EXIT_MODEL_STOP` (8)
the model stopped it (PST's low-voltage load switch, any other failed network solution, a
non-finite state), the record up to the stop intact. ``launch`` adds 3 (timeout), 4 (fault schedule
refused), 5 (degraded), 6 (record incomplete); 130 interrupted. (1 stays Python's own: an uncaught
exception.) In ``launch`` the plant process exits with the same codes and tells the recorder why
in its last Status note (:func:`stop_note`, :func:`parse_stop_note`).
"""
from __future__ import annotations

import re

#: a loss of synchronism or an island that cannot be simulated stopped the run (a physical end)
EXIT_GRID_STOP = 7
#: PST's load switch, another network failure or a non-finite state stopped the run (the model's end)
EXIT_MODEL_STOP = 8
STOP_CODES = (EXIT_GRID_STOP, EXIT_MODEL_STOP)
#: RunStopped kinds that are physical ends of the run
GRID_KINDS = ("loss_of_synchronism", "island")


def exit_code(stop) -> int:
    """The exit code of a run ended by ``stop`` (a RunStopped, or its summary record), 0 for None."""
    if stop is None:
        return 0
    kind = stop["kind"] if isinstance(stop, dict) else stop.kind
    return EXIT_GRID_STOP if kind in GRID_KINDS else EXIT_MODEL_STOP


def stop_record(stop) -> dict | None:
    """``summary.json``'s ``stopped``: kind, time [s], message and the details (units, buses,
    criterion); None when the run went to its end."""
    if stop is None:
        return None
    return {"kind": stop.kind, "t": stop.t, "message": str(stop), **stop.info}


def stop_line(stop, duration: float, what: str = "") -> str:
    """One console line: ``stopped at t = 0.467 of 2 s: loss of synchronism at t = ... (exit code 7)``."""
    rec = stop if isinstance(stop, dict) else stop_record(stop)
    head = f"{what}: " if what else ""
    return (f"{head}stopped at t = {rec['t']:.3f} of {duration:g} s: {rec['message']} "
            f"(exit code {exit_code(rec)})")


#: a few words for each RunStopped kind (tables)
KIND_WORDS = {"loss_of_synchronism": "loss of synchronism", "island": "an island cannot be simulated",
              "pst_load_switch": "PST load-switch stop", "network": "network solution failed",
              "state": "non-finite state"}


def stop_brief(rec: dict) -> str:
    """A table cell for a summary's ``stopped``: ``stopped at 2.61 s: loss of synchronism (G1-G13)``."""
    from plant.simulator import unit_list

    what = KIND_WORDS.get(rec["kind"], rec["kind"])
    if rec.get("machines"):
        what += f" ({unit_list(rec['machines'])})"
    elif rec.get("bus") is not None:
        what += f" (bus {rec['bus']})"
    return f"stopped at {rec['t']:.2f} s: {what}"


_NOTE = re.compile(r"^run stopped \((?P<kind>[a-z_]+), t = (?P<t>[-+0-9.eE]+) s(?:, units (?P<m>G[0-9]+(?: G[0-9]+)*))?"
                   r"(?:, bus (?P<bus>[0-9]+))?\): (?P<msg>.*)$", re.S)


def stop_note(stop) -> str:
    """The plant process's Status note for a stop: ``run stopped (loss_of_synchronism, t = 0.466667 s,
    units G9): loss of synchronism at t = 0.467 s: G9 (...)``."""
    extra = ""
    if stop.info.get("machines"):
        extra += ", units " + " ".join(stop.info["machines"])
    if stop.info.get("bus") is not None:
        extra += f", bus {int(stop.info['bus'])}"
    return f"run stopped ({stop.kind}, t = {stop.t:.6f} s{extra}): {stop}"


def parse_stop_note(note: str) -> dict | None:
    """A :func:`stop_note` back as ``summary.json``'s ``stopped`` (None if the note is not one)."""
    m = _NOTE.match(note or "")
    if m is None:
        return None
    rec = {"kind": m.group("kind"), "t": float(m.group("t")), "message": m.group("msg")}
    if m.group("m"):
        rec["machines"] = m.group("m").split()
    if m.group("bus"):
        rec["bus"] = int(m.group("bus"))
    return rec
