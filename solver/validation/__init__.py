"""Validation, a layer above the solver: closed forms (:mod:`~solver.validation.analytic`), the
closed-form cases (:mod:`~solver.validation.cases`), the extremes matrix
(:mod:`~solver.validation.extremes`) and the registry ``cellenv validate`` runs
(:mod:`~solver.validation.registry`).  Nothing in the solver's lower layers imports it."""
