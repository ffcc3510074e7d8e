"""Speed/accuracy presets of the CellMigration env.

=========  ==========  ==========  ============================================  ===============
preset     vertices    viscosity   time step                                     substeps/action
=========  ==========  ==========  ============================================  ===============
fast       642 (L3)    off         explicit, 0.8 × the stability estimate         ceil(0.2 τ/dt)
accurate   2562 (L4)   η_s=ζ_s=1   semi-implicit, dt = 0.2 τ (≈ 37 × the estimate) 1
=========  ==========  ==========  ============================================  ===============

Both start from ``solver.preset("migration")`` (R = 10, Γ₀ = 1, κ = 1, ξ = 0.5, ALE mesh
motion); the tension pattern comes from the actions, so the scene's own Γ₁ is set to 0.  The
stability estimate is taken once per env, on the initial sphere with a uniform tension at the
codec's upper bound Γ₀ + ΔΓ (the stiffest tension an action can produce).  0.8 is the largest
safety factor the solver recommends (solver/stepping/integrate.py); the fast preset runs 5,000 solver
steps (260 τ) under random actions of every codec without a failure (tests/test_env.py), while
1.0 × the estimate fails within a few hundred steps for the harmonics and patches codecs.  Each
action lasts ``action_period`` = 0.2 τ of simulated time by default, in both presets.

``accurate`` uses the semi-implicit stepper (solver/stepping/semi_implicit.py) with
``semi_steps_per_action`` steps per action (dt = action_period / that; ``dt_safety`` or a
``stepper="explicit"`` scene override falls back to 0.5 × the estimate).  It leaves migration
unbiased: the speed error stays the spatial −0.18 % of 2562 vertices (tests/test_env.py), at a
fraction of the cost of the explicit substeps it replaces (env steps/s: docs/performance.md §5);
shape relaxation is damped by ≈ −σΔt.  Its stabilizer CG is preconditioned by a lagged sparse
factor (solver/stepping/semi_implicit.py).

``fast`` stays explicit: one semi-implicit step of 0.2 τ (≈ 3× the estimate at 642 vertices) per
action instead of the 4 explicit substeps is no faster (docs/performance.md §5: every action changes
the tension pattern and Γ_s, so the stabilizer's CG still iterates, and at 642 vertices the
stabilizer costs about as much as the explicit steps it saves), and it would damp the shape dynamics
the ShapeControl env rewards (≈ −σΔt).
"""
from __future__ import annotations

ENV_PRESETS: dict[str, dict] = {
    "fast": {
        "scene": {"level": 3, "eta_s": 0.0, "zeta_s": 0.0, "mesh_motion": "ale"},
        "dt_safety": 0.8,
        "action_period": 0.2,
    },
    "accurate": {
        "scene": {"level": 4, "eta_s": 1.0, "zeta_s": 1.0, "mesh_motion": "ale", "stepper": "semi-implicit"},
        "dt_safety": 0.5,
        "semi_steps_per_action": 1,
        "action_period": 0.2,
    },
}


def env_preset(name: str) -> dict:
    """A copy of the named env preset (``fast`` or ``accurate``)."""
    if name not in ENV_PRESETS:
        raise ValueError(f"preset = {name!r} is invalid: allowed are {', '.join(ENV_PRESETS)}")
    p = ENV_PRESETS[name]
    return {**p, "scene": dict(p["scene"])}
