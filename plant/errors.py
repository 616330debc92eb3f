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
