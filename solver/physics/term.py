"""The extension point of the model: a :class:`Term` adds forces and an energy (docs/theory/terms.md).

A simulation's physics is the fused core (osmotic volume term, tension and Jülicher bending in one
face pass, :class:`solver.physics.terms.ForceModel`) plus a list of terms: the scene's (the A1 body
force, walls, ...) and the user's (``Simulation(scene, terms=[...])``).  Every consumer iterates
that one list: the force evaluation, ``sim.energies``, :meth:`Simulation.energy_at` /
:meth:`Simulation.force_at`, the remesher's energy gap and its correction, the explicit dt limit,
the semi-implicit stabilizer, the friction of the velocity solve, the step-length guard,
diagnostics, the recorders and checkpoints.

Units: lengths l, time τ, energies Γ₀ l², forces Γ₀ l, friction ξ per unit area (as ``Scene.xi``),
stiffness force/length.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Callable

import numpy as np


class _ReadOnly:
    """An array attribute of :class:`TermGeometry`: a read-only view of the pass's array (float64 for
    ``centroid``; a function is called first), made on first access and kept."""

    def __set_name__(self, owner, name):
        self.slot = getattr(owner, "_" + name)          # the slot's own descriptor
        self.as_float = name == "centroid"

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        a = self.slot.__get__(obj, cls)
        if a is None or (type(a) is np.ndarray and not a.flags.writeable
                         and not (self.as_float and a.dtype != np.float64)):
            return a
        if callable(a):
            a = a()
        if self.as_float:
            a = np.asarray(a, dtype=np.float64)
        a = _read_only(a)
        self.slot.__set__(obj, a)
        return a


class TermGeometry:
    """A read-only view of one evaluation pass (no array may be written).

    Attributes
    ----------
    X : (N, 3) positions [l]
    A : (N,) vertex areas (barycentric: a third of every incident face) [l²]
    vertex_normals : (N, 3) unit vertex normals (area-weighted mean of the incident face normals),
        computed on first access when the pass was given a function for them (a term that never
        reads them costs nothing)
    face_normals : (F, 3) unit face normals (outward for a counter-clockwise face)
    face_dbl : (F,) twice the face areas [l²]
    volume : enclosed volume [l³] (NaN for a periodic patch)
    centroid : (3,) volume centroid (the area centroid of a periodic patch) [l]
    faces : (F, 3) int vertex indices
    topology : :class:`solver.mesh.topology.Topology` of ``faces``
    time : simulation time of the pass [τ]
    gamma : (N,) the frozen tension Γ_i [Γ₀] of the pass, or None (tension off)
    """

    __slots__ = ("_X", "_A", "_vertex_normals", "_face_normals", "_face_dbl", "volume", "_centroid", "_faces",
                 "topology", "time", "_gamma", "n_vertices")

    def __init__(self, X, A, vertex_normals, face_normals, face_dbl, volume, centroid, faces, topology,
                 time=0.0, gamma=None):
        """``vertex_normals``: the (N, 3) array, or a function of no arguments that returns it.  The
        arrays are handed out as read-only views, each made when first read."""
        self._X = X
        self.n_vertices = X.shape[0]            # N (the number of rows of X)
        self._A = A
        self._vertex_normals = vertex_normals
        self._face_normals = face_normals
        self._face_dbl = face_dbl
        self.volume = float(volume)
        self._centroid = centroid
        self._faces = faces
        self.topology = topology
        self.time = float(time)
        self._gamma = gamma

    def positions_and_areas(self):
        """(X, A) of the pass as they are, not as read-only views: for the solver's own terms, which
        only read them (a term of yours reads :attr:`X`, :attr:`A`)."""
        return self._X, self._A

    X = _ReadOnly()
    A = _ReadOnly()
    vertex_normals = _ReadOnly()
    face_normals = _ReadOnly()
    face_dbl = _ReadOnly()
    centroid = _ReadOnly()
    faces = _ReadOnly()
    gamma = _ReadOnly()


def _read_only(a):
    v = a.view()
    v.flags.writeable = False
    return v


def geometry_of(X, faces, topology, *, time=0.0, gamma=None, A=None) -> TermGeometry:
    """A :class:`TermGeometry` of positions ``X`` (N, 3) on a closed mesh, computed in numpy
    (the solver's own passes give it for free; this serves the remesher, the bench reference and
    tests).  ``A`` (N,): the vertex areas, if already known."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    faces = np.ascontiguousarray(faces)
    p0, p1, p2 = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    dbl = np.sqrt(np.einsum("ij,ij->i", n, n))
    unit = n / dbl[:, None]
    nv = X.shape[0]
    if A is None:
        A = np.zeros(nv)
        np.add.at(A, faces.reshape(-1), np.repeat(dbl / 6.0, 3))
    vs = np.zeros((nv, 3))
    for c in range(3):
        np.add.at(vs, faces[:, c], n)
    vn = vs / np.sqrt(np.einsum("ij,ij->i", vs, vs))[:, None]
    v6 = np.einsum("ij,ij->i", p0, np.cross(p1, p2))
    vol = float(v6.sum() / 6.0)
    centroid = (v6[:, None] * (p0 + p1 + p2)).sum(axis=0) / (24.0 * vol) if vol != 0 else X.mean(axis=0)
    return TermGeometry(X, A, vn, unit, dbl, vol, centroid, faces, topology, time, gamma)


class Term:
    """One energy term (or given force) of the model.

    Subclass it, set :attr:`name` and implement :meth:`add_forces`; every other method has a safe
    default.  A term that needs a buffer per vertex or edge rebuilds it in :meth:`for_topology`.
    To make a term round-trip through scene.json and checkpoints, register its class
    (:func:`register_term`) and return ``{"type": <registered name>, **params}`` from
    :meth:`config`, where ``cls(**params)`` rebuilds it.

    Contract of one evaluation pass: :meth:`area_weights` (if any) is called first, then
    :meth:`add_forces`; both see the same :class:`TermGeometry`.
    """

    #: key of the term's energy in ``sim.energies`` (unique within a simulation)
    name: str = "term"
    #: True: the forces are −∂U/∂X of the returned energy (finite-difference checkable; they enter the
    #: explicit stability estimate and the remesher's energy gap). False: a given force (energy 0),
    #: such as the A1 body force.
    conservative: bool = True

    def add_forces(self, geometry: TermGeometry, out: np.ndarray) -> float:
        """Add −∂U/∂X into ``out`` (N, 3) [Γ₀ l] and return U [Γ₀ l²].

        With :meth:`area_weights`, leave out the part Σ_i w_i ∂A_i/∂X (the core's face pass adds
        it) but return the whole U."""
        raise NotImplementedError(f"{type(self).__name__}.add_forces")

    def normal_stiffness(self, geometry: TermGeometry) -> np.ndarray | None:
        """(N,) bound on ∂²U/∂x_n² per vertex along its normal [Γ₀] (force/length), or None (0).

        Enters the explicit dt limit (dt ≤ 2 ξ_i A_i / k_i) and the semi-implicit stabilizer."""
        return None

    def friction(self, geometry: TermGeometry) -> np.ndarray | None:
        """(N,) friction coefficient ξ_i added to ``Scene.xi`` (per unit area) [Γ₀ τ / l²], or None (0).

        It resists the velocity itself (contact friction, against a wall at rest), not the
        velocity relative to the scene's flow."""
        return None

    def max_step_fraction(self, geometry: TermGeometry, displacement: np.ndarray) -> float:
        """The fraction in (0, 1] of the step's displacement (N, 3) [l] that keeps the term's
        guarantee (e.g. no vertex crosses more than part of its gap to a wall); 1.0 by default.

        The stepper scales the step (a shorter dt, recorded in ``dt_history``)."""
        return 1.0

    def area_weights(self, geometry: TermGeometry) -> np.ndarray | None:
        """(N,) weights w_i with ∂U/∂X ⊃ Σ_i w_i ∂A_i/∂X, added to the core's face pass like a
        tension (saves the term a face pass); None: none."""
        return None

    def for_topology(self, topology) -> "Term":
        """The term for a new mesh connectivity (after a remesh): rebuild buffers; default ``self``."""
        return self

    def config(self) -> dict | None:
        """``{"type": <registered name>, **params}`` (JSON), or None: not registered (a user term
        that cannot be saved; a checkpoint of a run with it is refused)."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


# -- the registry ------------------------------------------------------------------------------------
_REGISTRY: dict[str, type] = {}


def register_term(name: str) -> Callable[[type], type]:
    """Class decorator: register a :class:`Term` subclass under ``name`` so that a config
    ``{"type": name, **params}`` rebuilds it as ``cls(**params)`` (checkpoints, scene files).

    Registering the same class again is harmless; another class under a taken name is an error."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_term: name = {name!r} is invalid: allowed is a non-empty string")

    def deco(cls):
        if not (isinstance(cls, type) and issubclass(cls, Term)):
            raise TypeError(f"register_term({name!r}): {cls!r} is not a solver.Term subclass")
        old = _REGISTRY.get(name)
        if old is not None and old.__qualname__ != cls.__qualname__:
            raise ValueError(f"register_term: the name {name!r} is taken by {old.__qualname__}")
        _REGISTRY[name] = cls
        return cls
    return deco


def registered_terms() -> tuple[str, ...]:
    """The registered term type names, sorted."""
    return tuple(sorted(_REGISTRY))


def term_from_config(config) -> Term:
    """The term a :meth:`Term.config` dict describes (raises ``ValueError`` naming the type)."""
    if not isinstance(config, dict) or not isinstance(config.get("type"), str):
        raise ValueError(f"term config {config!r} is invalid: allowed is a dict with a 'type' string")
    kind = config["type"]
    cls = _REGISTRY.get(kind)
    if cls is None:
        raise ValueError(f"term type {kind!r} is not registered: allowed is one of {list(registered_terms())} "
                         f"(register the class with solver.register_term({kind!r}) before loading)")
    params = {k: v for k, v in config.items() if k != "type"}
    try:
        return cls(**params)
    except (TypeError, ValueError) as e:
        raise ValueError(f"term config of type {kind!r} is invalid: {e}") from None


def check_terms(terms, reserved=()) -> tuple:
    """``terms`` as a tuple of :class:`Term` instances with unique names (not in ``reserved``)."""
    out = tuple(terms)
    seen = set(reserved)
    for t in out:
        if not isinstance(t, Term):
            raise TypeError(f"terms: {t!r} is not a solver.Term instance (subclass solver.Term)")
        if not isinstance(t.name, str) or not t.name:
            raise ValueError(f"terms: {type(t).__name__}.name = {t.name!r} is invalid: allowed is a non-empty string")
        if t.name in seen:
            raise ValueError(f"terms: the name {t.name!r} of {type(t).__name__} is taken: allowed is a name "
                             f"other than {sorted(seen)}")
        seen.add(t.name)
    return out


# -- the energies of one pass --------------------------------------------------------------------------
CORE_NAMES = ("osmotic", "tension", "bending")


class Energies(Mapping):
    """Energy breakdown of one pass in units of Γ₀ l²: a mapping name → energy.

    The core's three names (``osmotic``, ``tension``, ``bending``; 0 when off) are always present and
    readable as attributes too; every :class:`Term` adds its :attr:`Term.name`.  ``total`` is the
    sum; ``total_mean_curvature`` the Jülicher M_t of the pass (NaN when bending is off).
    """

    __slots__ = ("osmotic", "tension", "bending", "total_mean_curvature", "_terms")

    def __init__(self, osmotic: float = 0.0, tension: float = 0.0, bending: float = 0.0,
                 total_mean_curvature: float = float("nan")):
        self.osmotic = osmotic
        self.tension = tension
        self.bending = bending
        self.total_mean_curvature = total_mean_curvature
        self._terms = None

    def add(self, name: str, energy: float) -> None:
        if self._terms is None:
            self._terms = {}
        self._terms[name] = float(energy)

    @property
    def total(self) -> float:
        t = self.osmotic + self.tension + self.bending
        if self._terms:
            for v in self._terms.values():
                t += v
        return t

    def keys(self):
        return list(CORE_NAMES) + (list(self._terms) if self._terms else [])

    def __getitem__(self, name):
        if name in CORE_NAMES:
            return getattr(self, name)
        if self._terms and name in self._terms:
            return self._terms[name]
        raise KeyError(name)

    def __contains__(self, name):
        return name in CORE_NAMES or bool(self._terms and name in self._terms)

    def __iter__(self):
        return iter(self.keys())

    def __len__(self):
        return 3 + (len(self._terms) if self._terms else 0)

    def items(self):
        return [(k, self[k]) for k in self.keys()]

    def values(self):
        return [self[k] for k in self.keys()]

    def get(self, name, default=None):
        return self[name] if name in self else default

    def to_dict(self) -> dict:
        return dict(self.items())

    def __eq__(self, other):
        if isinstance(other, Energies):
            return self.to_dict() == other.to_dict() and (
                self.total_mean_curvature == other.total_mean_curvature
                or (math.isnan(self.total_mean_curvature) and math.isnan(other.total_mean_curvature)))
        return NotImplemented

    def __repr__(self):
        body = ", ".join(f"{k}={v!r}" for k, v in self.items())
        return f"Energies({body}, total_mean_curvature={self.total_mean_curvature!r})"
