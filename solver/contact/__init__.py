"""Membrane–membrane contact between closed meshes: exact point–triangle distances
(:mod:`solver.primitives.closest`, shared with the walls' face checks), a hashed uniform-grid broad phase
(:mod:`~solver.contact.grid`), the pair pass that turns contacts into forces (:mod:`~solver.contact.pairs`),
edge–edge distances and the caps they set (:mod:`~solver.contact.edges`) and inside tests
(:mod:`~solver.contact.winding`).  docs/theory/many_cells.md."""
