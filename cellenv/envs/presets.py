"""Speed/accuracy presets of the CellMigration env (and of the task variants built on it).

=========  ==========  ==========  ==================================================  ===============
preset     vertices    viscosity   time step                                           substeps/action
=========  ==========  ==========  ==================================================  ===============
draft      162 (L2)    off         explicit, 0.1 τ (≈ 0.17 × the stability estimate)    2
fast       642 (L3)    off         explicit, 0.05 τ (≈ 0.77 × the stability estimate)   4
accurate   2562 (L4)   η_s=ζ_s=1   semi-implicit, dt = 0.2 τ (≈ 37 × the estimate)      1
=========  ==========  ==========  ==================================================  ===============

All start from ``solver.preset("migration")`` (R = 10, Γ₀ = 1, κ = 1, ξ = 0.5, ALE mesh
motion); the tension pattern comes from the actions, so the scene's own Γ₁ is set to 0.  The
stability estimate is taken once per env, on the initial sphere with a uniform tension at the
codec's upper bound Γ₀ + ΔΓ (the stiffest tension an action can produce).  The explicit presets
take at most ``dt_safety`` = 0.8 × that estimate (the largest safety factor the solver recommends,
solver/stepping/integrate.py); an action lasts exactly ``action_period`` = 0.2 τ, so the step is
action_period / ceil(action_period / (0.8 × estimate)), and at least ``min_substeps``: 4 substeps
of 0.05 τ at level 3.  At level 2 (estimate 0.57 τ) one step of 0.2 τ per action would do for a
slowly changing action, but a new random action every step trips the solver's period-2 flicker
check within a few hundred actions (3 of 3 seeds); ``draft`` takes 2 substeps of 0.1 τ, which ran
3 × 3,000 random actions per codec without a failure.  tests/test_env.py runs 5,000 solver steps of
the fast preset under random actions of every codec without a failure (1.0 × the estimate fails
within a few hundred steps for the harmonics and patches codecs); tests/test_env_action_duration.py
runs the draft preset likewise.

``accurate`` uses the semi-implicit stepper (solver/stepping/semi_implicit.py) with
``semi_steps_per_action`` steps per action (dt = action_period / that; ``dt_safety`` or a
``stepper="explicit"`` scene override falls back to 0.5 × the estimate).  It leaves migration
unbiased (the speed error stays the spatial one of 2562 vertices, tests/test_env.py); shape
relaxation is damped by ≈ −σΔt.  ``fast`` stays explicit: at 642 vertices one semi-implicit step
per action costs about as much as the explicit substeps it replaces, and it would damp the shape
dynamics the ShapeControl env rewards.

What each preset gives up (migration-speed and l = 2 relaxation errors against the closed forms)
and its env steps/s: docs/guide/steer.md, "Presets: what each gives up" (``python examples/bench_env.py --tradeoff``).
"""
from __future__ import annotations

ENV_PRESETS: dict[str, dict] = {
    "draft": {
        "scene": {"level": 2, "eta_s": 0.0, "zeta_s": 0.0, "mesh_motion": "ale"},
        "dt_safety": 0.8,
        "min_substeps": 2,
        "action_period": 0.2,
    },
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
    """A copy of the named env preset (``draft``, ``fast`` or ``accurate``)."""
    if name not in ENV_PRESETS:
        raise ValueError(f"preset = {name!r} is invalid: allowed are {', '.join(ENV_PRESETS)}")
    p = ENV_PRESETS[name]
    return {**p, "scene": dict(p["scene"])}
