"""The model's terms: energies and their forces (osmotic volume, tension, bending, body force), tension
patterns, external flows, and the dissipation (friction and the membrane-viscosity operator with its
velocity solver).  Builds on :mod:`solver.mesh`."""
