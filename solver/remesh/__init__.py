"""Dynamic remeshing: the pass (:mod:`solver.remesh.remesher`), the local split/collapse/flip operations
(:mod:`solver.remesh.ops`) and the tangential relaxation with gap correction
(:mod:`solver.remesh.correction`).  Builds on :mod:`solver.mesh`."""
