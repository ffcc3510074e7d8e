"""Energy terms and the internal force they produce (docs/theory/model.md §1.2, §2.2).

U = U_V + Σ_i Γ_i A_i + 2κ Σ_i M_i²/A_i, with

* osmotic volume term  U_V = −Π₀ V_ref ln(V / V_ref)         (pressure Π₀ V_ref / V)
* surface tension      Σ_i Γ_i A_i, Γ held fixed in the gradient (active stress)
* Jülicher bending     2κ Σ_i M_i²/A_i  (a sphere gives 8πκ)

:class:`ForceModel` is the fused core of the model: it evaluates only the parts its scene switches
on, with preallocated buffers, in at most three passes: one edge pass for curvature and one for its
gradient (bending only), and one fused face pass for the area-weighted tension, the bending area
term, the osmotic volume gradient and the area weights of the other terms
(:meth:`solver.physics.term.Term.area_weights`).  Everything else is a
:class:`~solver.physics.term.Term` beside it, such as the A1 body force :class:`CounterflowSlabs`,
an external force density b(x) per unit area (not an energy): F_i += A_i b(x_i).
"""
from __future__ import annotations

import numpy as np

from solver.mesh.geometry import (add_area_volume_gradient, add_area_volume_gradient_cached, add_dihedral_gradient,
                       bending_weights, dihedral_pass, start_forces)
from solver.mesh.topology import Topology
from solver.physics.term import Energies, Term, register_term

__all__ = ["CounterflowSlabs", "Energies", "ForceModel", "virial_pi0"]


def virial_pi0(gamma0: float, area: float, v_ref: float) -> float:
    """Π₀ that makes the initial mesh an equilibrium of tension + osmosis (docs/theory/model.md §4d.3).

    Summing x_i·F_i = 0 at V = V_ref gives Π₀ = 2Γ₀A/(3V_ref) (= 2Γ₀/R on a sphere).
    """
    return 2.0 * gamma0 * area / (3.0 * v_ref)


@register_term("counterflow_slabs")
class CounterflowSlabs(Term):
    """Body force density f·s(y)·x̂ with s = sgn sin(2πy/L_y) (docs/theory/model.md §4a, A1 case).

    Two counter-flowing slabs of width L_y/2; the steady profile is plane Poiseuille with
    v_max = f L_y²/(32 η_s) at y = L_y/4.  s and the vertex areas are frozen (not differentiated):
    a given force, not an energy (:attr:`~solver.physics.term.Term.conservative` False, energy 0).
    Built from ``Scene.body_force`` (f) and ``Scene.box[1]`` (L_y).
    """

    name = "body_force"
    conservative = False

    def __init__(self, f: float, ly: float):
        self.f = float(f)
        self.ly = float(ly)

    def add_forces(self, geometry, out) -> float:
        """out += A_i b(x_i); returns 0 (no energy)."""
        out += geometry.A[:, None] * self.density(geometry.X)
        return 0.0

    def config(self) -> dict:
        return {"type": "counterflow_slabs", "f": self.f, "ly": self.ly}

    def density(self, X: np.ndarray) -> np.ndarray:
        s = np.sign(np.sin(2.0 * np.pi * X[:, 1] / self.ly))
        # rows on a slab boundary (y = 0, L_y/2 mod L_y) carry no force, from either side
        d = np.mod(X[:, 1], self.ly / 2.0)
        s[np.minimum(d, self.ly / 2.0 - d) <= 1e-9 * self.ly] = 0.0
        b = np.zeros_like(X)
        b[:, 0] = self.f * s
        return b


class ForceModel:
    """The fused core: F = −∂U/∂x (Γ fixed) of the osmotic, tension and bending energy.

    Parameters
    ----------
    topology : Topology of the current mesh (rebuild the model after remeshing).
    kappa : bending rigidity (0 → no bending passes).
    pi0, v_ref : osmotic modulus and reference volume (``pi0 = 0`` → no osmotic term).
    tension_on : whether Γ_i enters at all.
    """

    def __init__(self, topology: Topology, *, kappa: float, pi0: float, v_ref: float, tension_on: bool):
        self.topology = topology
        self.kappa = float(kappa)
        self.pi0 = float(pi0)
        self.v_ref = float(v_ref)
        self.tension_on = bool(tension_on)
        n, e = topology.n_vertices, topology.n_edges
        self._theta = np.empty(e)
        self._length = np.empty(e)
        self._M = np.empty(n)
        self._w = np.zeros(n)
        self._wb = np.empty(n)

    @property
    def needs_face_pass(self) -> bool:
        return self.tension_on or self.kappa > 0 or self.pi0 > 0

    def evaluate(self, X: np.ndarray, A: np.ndarray, volume: float, gamma: np.ndarray | None,
                 out: np.ndarray, normals=None, dbl=None, area_weights=None) -> Energies:
        """Write the core's forces (N, 3) into ``out`` and return the energies.

        ``A`` are the vertex areas and ``volume`` the enclosed volume of ``X`` (from the
        geometry pass); ``gamma`` (N,) the frozen tension, ignored when tension is off.
        ``normals`` (F, 3) and ``dbl`` (F,), the unit face normals and |N_T| of the same pass,
        save the area/volume gradient its cross products when given.  ``area_weights`` (N,): the
        other terms' w_i, added to the face pass's weights (their energy is theirs to report).
        """
        t = self.topology
        en = Energies()
        w = self._w
        g = gamma if self.tension_on else w
        en.tension = start_forces(g, A, self.tension_on, w, out)      # out = 0, w = Γ
        if self.kappa > 0:
            M = self._M
            en.total_mean_curvature = dihedral_pass(X, t.edges, t.edge_opposite, self._theta, self._length, M)
            # H_i = M_i/A_i; dihedral weights κH_i; ∂U/∂A_i = Γ_i − 2κH_i²
            en.bending = bending_weights(M, A, self.kappa, w, self._wb)
            add_dihedral_gradient(X, t.edges, t.edge_opposite, self._theta, self._length, self._wb, -1.0, out)
        if area_weights is not None:
            w += area_weights
        p = 0.0
        if self.pi0 > 0:
            p = self.pi0 * self.v_ref / volume          # osmotic pressure Δp
            en.osmotic = -self.pi0 * self.v_ref * np.log(volume / self.v_ref)
        if self.needs_face_pass or area_weights is not None:
            if dbl is not None:
                add_area_volume_gradient_cached(X, t.faces, normals, dbl, w, -1.0, p, out)
            else:
                add_area_volume_gradient(X, t.faces, w, -1.0, p, out)
        return en

    def total_mean_curvature(self, X: np.ndarray) -> float:
        t = self.topology
        return dihedral_pass(X, t.edges, t.edge_opposite, self._theta, self._length, self._M)
