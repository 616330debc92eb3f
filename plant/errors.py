"""Exceptions of the plant package. Every error a user can trigger with bad input derives from
:class:`GridMPCError`, so callers can catch one type and print a clear message."""


class GridMPCError(Exception):
    """Base class of all gridmpc errors caused by input (case, scenario, settings, messages)."""


class CaseError(GridMPCError, ValueError):
    """A case file is malformed or physically inconsistent. The message names table, row, column."""


class ScenarioError(GridMPCError, ValueError):
    """A scenario file or event is malformed (unknown kind, bus, line, negative time...)."""


class SettingsError(GridMPCError, ValueError):
    """An out-of-range or inconsistent setting (step size, duration, horizon...)."""


class SimulationError(GridMPCError, RuntimeError):
    """The simulation cannot continue (network solution diverged, state became non-finite)."""


class ConvergenceError(SimulationError):
    """A Newton iteration (power flow or network solution) did not converge."""


class NetworkSolutionError(ConvergenceError):
    """The network solution failed. ``bus``: external number of the worst bus (largest current
    mismatch), ``mismatch`` [pu]; ``load_switch``: a non-conforming load crossed the 0.5 pu switch
    during the iterations (the bus named is one of those)."""

    def __init__(self, message: str, bus: int | None = None, mismatch: float = float("nan"),
                 load_switch: bool = False):
        super().__init__(message)
        self.bus, self.mismatch, self.load_switch = bus, mismatch, load_switch


class RunStopped(SimulationError):
    """A run ended before its end time, for the reason ``kind`` at time ``t`` [s]:
    ``loss_of_synchronism``, ``pst_load_switch`` (PST's 0.5 pu load switch makes the network
    solution fail, as PST's own run does), ``island`` (an island that cannot be simulated),
    ``network`` (the network solution failed otherwise), ``state`` (a non-finite state).
    ``info``: details (units, buses, criterion)."""

    def __init__(self, kind: str, t: float, message: str, info: dict | None = None):
        super().__init__(message)
        self.kind, self.t, self.info = kind, float(t), dict(info or {})
