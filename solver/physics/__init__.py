"""The model: the fused core (osmotic volume, tension, bending), the :class:`~solver.physics.term.Term`
extension point and the term list (the A1 body force, user terms), tension patterns, external flows, and
the dissipation (friction and the membrane-viscosity operator with its velocity solver).  Builds on
:mod:`solver.mesh`."""
