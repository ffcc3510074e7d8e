"""Time stepping: the explicit stability estimate and blow-up monitor, the semi-implicit normal-mode
stabilizer, and ALE mesh motion.  Builds on :mod:`solver.mesh`."""
