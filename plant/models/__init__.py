"""Device models, one module per family, each vectorized over all units of its kind.

Every module has a ``*Params`` dataclass of arrays built from a case table, an ``init`` that
computes the equilibrium states from the load flow, and pure functions for the algebraic outputs and
the state derivatives (the equations are PST 3.0's, named per function; the conventions: plant/README.md)."""
