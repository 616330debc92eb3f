"""Device models, one module per family, each vectorized over all units of its kind.

Every module has a ``*Params`` dataclass of arrays built from a case table, an ``init`` that
computes the equilibrium states from the load flow, and pure functions for the algebraic outputs and
the state derivatives (PST_MODELS.md gives the equations; docs/plant.md the conventions)."""
