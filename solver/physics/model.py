"""The term list of a simulation: which :class:`~solver.physics.term.Term` objects a scene adds, and the
sums every consumer takes over the list (docs/theory/terms.md).

:func:`scene_terms` is the one place where a scene's parameters become terms (a term that is off is
absent).  :class:`TermList` holds the scene's terms and the user's, knows which of them override
each optional method (so that a list without friction, stiffness or step guards costs nothing), and
gives the per-vertex sums: added friction ξ_i, normal stiffness k_i, area weights w_i and the step
fraction.
"""
from __future__ import annotations

import numpy as np

from solver.physics.term import CORE_NAMES, Term, TermGeometry, check_terms
from solver.physics.reductions import first_invalid


def scene_terms(scene) -> list:
    """The built-in terms ``scene`` switches on, beside the fused core (osmotic, tension, bending)."""
    from solver.physics.terms import CounterflowSlabs
    out = []
    if scene.body_force:
        out.append(CounterflowSlabs(scene.body_force, scene.box[1]))
    if scene.walls:
        from solver.physics.walls import WallTerm
        out.append(WallTerm.from_scene(scene))
    return out


def _overrides(term, method) -> bool:
    return getattr(type(term), method) is not getattr(Term, method)


class TermList:
    """The terms beside the core, for one topology.

    ``terms``: :class:`Term` instances (unique names, none of the core's).  ``user``: the names
    of those the caller passed in (``Simulation(terms=...)``), which a checkpoint must save.
    """

    def __init__(self, terms=(), user=()):
        self.terms = check_terms(terms, reserved=CORE_NAMES)
        self.user = tuple(user)
        t = self.terms
        self.conservative = tuple(x for x in t if x.conservative)
        # (a term whose ``friction_off`` is true returns None from friction() for good: e.g. walls with ξ_w = 0)
        self.with_friction = tuple(x for x in t if _overrides(x, "friction") and not getattr(x, "friction_off", False))
        self.with_stiffness = tuple(x for x in t if _overrides(x, "normal_stiffness"))
        self.with_step_limit = tuple(x for x in t if _overrides(x, "max_step_fraction"))
        self.with_area_weights = tuple(x for x in t if _overrides(x, "area_weights"))

    def __len__(self):
        return len(self.terms)

    def __iter__(self):
        return iter(self.terms)

    def __bool__(self):
        return bool(self.terms)

    @property
    def names(self) -> tuple:
        return tuple(x.name for x in self.terms)

    def for_topology(self, topology) -> "TermList":
        """Every term rebuilt for ``topology`` (after a remesh)."""
        return TermList([x.for_topology(topology) for x in self.terms], self.user)

    def user_configs(self) -> list:
        """``config()`` of every user term; raises ``ValueError`` naming a term that has none."""
        out = []
        for x in self.terms:
            if x.name not in self.user:
                continue
            c = x.config()
            if c is None:
                raise ValueError(f"the term {x.name!r} ({type(x).__name__}) has no config(): register its "
                                 f"class with solver.register_term and return {{'type': ..., **params}} from "
                                 f"config() to make it resumable")
            out.append(c)
        return out

    # -- sums over the list ---------------------------------------------------------------------------
    @staticmethod
    def _sum(terms, method, geometry, nonnegative=False) -> np.ndarray | None:
        # one contributing term: its own array, as a read-only view (no copy); several: a new array
        total = None
        own = False
        n = geometry.n_vertices
        for x in terms:
            a = getattr(x, method)(geometry)
            if a is None:
                continue
            if not (type(a) is np.ndarray and a.dtype == np.float64):
                a = np.asarray(a, dtype=np.float64)
            if a.shape != (n,):
                raise ValueError(f"term {x.name!r}: {method}() returned shape {a.shape}: allowed is "
                                 f"({n},) or None")
            bad = first_invalid(a, True) if nonnegative else -1
            if bad >= 0:
                raise ValueError(f"term {x.name!r}: {method}() is {float(a[bad])!r} at vertex {bad}: allowed are "
                                 f"finite values >= 0")
            if total is None:
                total, own = a, True
            else:
                total, own = total + a, False
        if own and total.flags.writeable:        # (an array the term hands out read-only is passed on)
            total = total.view()
            total.flags.writeable = False
        return total

    def area_weights(self, geometry: TermGeometry, terms=None):
        """Σ of the terms' w_i (N,), or None."""
        return self._sum(self.with_area_weights if terms is None else
                         [x for x in terms if _overrides(x, "area_weights")], "area_weights", geometry)

    def friction(self, geometry: TermGeometry):
        """Σ of the terms' added ξ_i (N,), or None."""
        return self._sum(self.with_friction, "friction", geometry, True) if self.with_friction else None

    def stiffness(self, geometry: TermGeometry):
        """Σ of the terms' normal stiffness k_i (N,), or None."""
        return self._sum(self.with_stiffness, "normal_stiffness", geometry, True) if self.with_stiffness else None

    def step_fraction(self, geometry: TermGeometry, displacement: np.ndarray) -> float:
        """The smallest :meth:`Term.max_step_fraction` of the list (1.0 without guards)."""
        f = 1.0
        for x in self.with_step_limit:
            q = float(x.max_step_fraction(geometry, displacement))
            if not (0.0 < q <= 1.0):
                raise ValueError(f"term {x.name!r}: max_step_fraction() returned {q!r}: allowed is a "
                                 f"number in (0, 1]")
            f = min(f, q)
        return f

    def add_forces(self, geometry: TermGeometry, out: np.ndarray, energies, terms=None) -> None:
        """Every term's forces into ``out`` and its energy into ``energies``."""
        for x in (self.terms if terms is None else terms):
            energies.add(x.name, x.add_forces(geometry, out))
