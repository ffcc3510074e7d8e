"""Checkpoint and resume: a :class:`~solver.simulation.Simulation` to one ``.npz`` file and back.

This module takes a simulation's state and gives back the pieces to rebuild one; it never imports
:mod:`solver.simulation` (:meth:`Simulation.from_checkpoint` assembles them).

What is saved is everything the future of the run depends on, so a resumed run is bitwise
identical to an uninterrupted one: the scene, :meth:`Simulation.state_dict` (gathered and put back
by the simulation itself), the configs of the user terms (rebuilt from the term registry,
:func:`solver.register_term`; a term without one is refused by name, never dropped), the current mesh (positions and faces) with its
edge tables in the order the force kernels sum over them, time, step count, dt and its stability
estimate and cap, the reference volume and Π₀, the velocity history that warm-starts the solves
(and the semi-implicit correction's), the adaptive-dt controller's memory, the tension field
(uniform, polarized or per-vertex) or the regulator's amounts and its diffusion limit
(``Scene.regulator``; a source callable cannot be saved), the blow-up monitor's memory, the remeshing trigger,
step-size tracker and half-edge structure (its element order decides the order of the next
pass's operations), the dt summary and history, and optionally a numpy ``Generator``'s state.

Format: ``numpy.savez`` arrays plus one JSON header (``format``: ``cellenv-checkpoint``,
``version``: 2, the package version, a physics fingerprint); nothing is pickled and loading uses
``allow_pickle=False``.  The file is written to a temporary name in the target folder and
renamed, so an interrupted save never leaves a half-written checkpoint.

Reading trusts nothing: the header is checked against :data:`HEADER` (types, ranges, required
keys, nesting and size limits; :mod:`solver.schema`), every array against the shape and dtype
the header implies, the indices against the mesh, the scene and tension against the
fingerprint.  Any problem raises :class:`CheckpointError` naming the file and the field.
Custom Python objects (a callable flow, a tension class of your own) cannot be saved;
:func:`save` says so instead of writing a checkpoint that would not resume.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import tempfile
import warnings
import zipfile

import numpy as np

from solver import schema as sch
from solver.mesh.halfedge import HalfEdgeMesh
from solver.mesh.mesh import Mesh
from solver.mesh.topology import Topology, build_topology
from solver.physics.flows import CallableFlow
from solver.physics.tension import PolarizedTension, UniformTension, VertexTension
from solver.physics.term import term_from_config
from solver.scene import Scene

FORMAT = "cellenv-checkpoint"
VERSION = 2
#: numpy bit generators a checkpoint may name (nothing else of numpy is looked up by name)
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
#: the half-edge structure's arrays (HalfEdgeMesh attributes), saved as ``he_<name>``
HALFEDGE_ARRAYS = ("hv", "hn", "hf", "vh", "val", "fh", "X", "fields", "labels", "cnt", "mark")
#: at most this many velocities older than v_prev2 are saved (v_prev3, ...: the viscous warm start,
#: solver.physics.dissipation.WARM_START_ORDER − 2 of them)
OLDER_VELOCITIES_MAX = 8
#: what the semi-implicit stabilizer's lagged factor is built from, saved as ``stab_ref_<name>``
STABILIZER_REFERENCE_ARRAYS = ("x", "normals", "A", "d")
TOPOLOGY_ARRAYS = ("edges", "edge_opposite", "edge_faces", "edge_face_corner", "neighbor_ptr", "neighbor_idx")


class CheckpointError(ValueError):
    """A checkpoint cannot be written or read (names the file, the field and the reason)."""


class CheckpointVersionWarning(UserWarning):
    """The checkpoint was written by another package version: the continuation is valid but may
    not be bitwise identical to one by the version that wrote it."""


# -- the header's schema ---------------------------------------------------------------------------
_POS = sch.Num(gt=0)
HEADER = sch.Obj({
    "format": sch.Str(choices=(FORMAT,)),
    "version": sch.Int(ge=1, le=VERSION),
    "scene": sch.Obj({}, extra=sch.AnyJSON(max_items=10_000)),
    "time": sch.Num(ge=0),
    "step_count": sch.Int(ge=0),
    "dt": _POS,
    "dt_stability": sch.Num(gt=0, finite=False, nullable=True),
    "dt_max": _POS,
    "dt_prev": sch.Num(gt=0, nullable=True),
    "length_scale": _POS,
    "v_ref": sch.Num(gt=0, nan=True, nullable=True),       # NaN / null: a periodic patch has no volume
    "pi0": sch.Num(ge=0),
    "tension": sch.OneOf(
        sch.Obj({"kind": sch.Str(choices=("uniform",)), "gamma0": sch.Num()}),
        sch.Obj({"kind": sch.Str(choices=("polarized",)), "gamma0": sch.Num(), "gamma1": sch.Num()}),
        sch.Obj({"kind": sch.Str(choices=("vertex",))}), nullable=True),      # null: the regulator sets Γ
    "tension_on": sch.Bool(),
    "monitor": sch.Obj({"passive": sch.Bool(), "flicker_run": sch.Int(ge=0),
                        "last_energy": sch.Num(finite=False, nullable=True)}, nullable=True),
    "remesh_trigger": sch.Obj({"steps": sch.Int(ge=0), "displacement": sch.Num(ge=0)}, nullable=True),
    "dt_tracker": sch.Obj({"omega0": sch.Num(gt=0, nullable=True), "c": sch.Num(gt=0, nullable=True),
                           "age": sch.Int(ge=0), "full_estimates": sch.Int(ge=0)}, nullable=True),
    "l_d": sch.Num(gt=0, nullable=True),
    "remesh_passes": sch.Int(ge=0),
    "rng": sch.AnyJSON(max_items=1000, nullable=True),
    "rng_kind": sch.Str(choices=BIT_GENERATORS, nullable=True),
}, optional={                                               # version 2
    "package_version": sch.Str(max_len=64),
    "fingerprint": sch.Obj({"scene": sch.Str(max_len=64), "tension": sch.Str(max_len=64)}),
    "arrays": sch.List(sch.Str(max_len=64), max_len=64),
    "dt_summary": sch.Obj({"limit": sch.Int(ge=0, nullable=True), "count": sch.Int(ge=0),
                           "min": sch.Num(gt=0, nullable=True), "max": sch.Num(gt=0, nullable=True),
                           "sum": sch.Num(ge=0)}),
    "halfedge": sch.Obj({"dirty": sch.Bool(), "stamp": sch.Int(ge=0), "passes": sch.Int(ge=0)},
                        nullable=True),
    "topology_saved": sch.Bool(),
    "dt_regulator": sch.Num(gt=0, finite=False, nullable=True),  # with Scene.regulator
    "regulator_pending": sch.Num(ge=0),
    # the semi-implicit stabilizer's lagged factor was built from arrays stab_ref_* and these
    "stabilizer_reference": sch.Obj({"gamma": sch.Num(ge=0), "dt": sch.Num(gt=0),
                                     "first_iterations": sch.Int(ge=0, nullable=True),
                                     "excess_iterations": sch.Int(ge=0)}, nullable=True),
    # the configs of the user terms (Simulation(terms=...)); rebuilt from the term registry
    "terms": sch.List(sch.Obj({"type": sch.Str(max_len=64)}, extra=sch.AnyJSON(max_items=10_000)), max_len=64),
}, extra=sch.AnyJSON(max_items=100_000))   # state a newer field adds: plain JSON (give it a node above)
_V2_KEYS = ("package_version", "fingerprint", "arrays", "dt_summary", "halfedge", "topology_saved")


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, allow_nan=True).encode()).hexdigest()


def fingerprint(scene_dict: dict, tension_meta: dict, arrays: dict) -> dict:
    """SHA-256 of the scene's parameters and of the tension state (header and arrays)."""
    t = dict(tension_meta or {})
    for k in ("tension_direction", "tension_values"):
        if k in arrays:
            t[k] = hashlib.sha256(np.ascontiguousarray(arrays[k], dtype="<f8").tobytes()).hexdigest()
    return {"scene": _digest(scene_dict), "tension": _digest(t)}


def _tension_state(tension, arrays):
    if isinstance(tension, UniformTension):
        return {"kind": "uniform", "gamma0": tension.gamma0}
    if isinstance(tension, PolarizedTension):
        arrays["tension_direction"] = np.asarray(tension.direction, dtype=np.float64)
        return {"kind": "polarized", "gamma0": tension.gamma0, "gamma1": tension.gamma1}
    if isinstance(tension, VertexTension):
        arrays["tension_values"] = np.asarray(tension.values, dtype=np.float64)
        return {"kind": "vertex"}
    raise CheckpointError(f"cannot checkpoint a tension of type {type(tension).__name__}: allowed are "
                          f"UniformTension, PolarizedTension and VertexTension")


def _make_tension(meta, arrays):
    kind = meta["kind"]
    if kind == "uniform":
        return UniformTension(meta["gamma0"])
    if kind == "polarized":
        t = PolarizedTension(meta["gamma0"], meta["gamma1"], arrays["tension_direction"])
        t.direction = np.array(arrays["tension_direction"])      # exactly the saved unit vector
        return t
    return VertexTension(np.array(arrays["tension_values"]))


def save(sim, path, *, rng: np.random.Generator | None = None) -> str:
    """Write ``sim`` (and optionally ``rng``'s state) to ``path`` (``.npz`` is appended if missing).

    Returns the path written.  Raises :class:`CheckpointError` for state that cannot be saved.
    """
    from solver import __version__
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    if isinstance(sim.flow, CallableFlow) or type(sim.flow) is not type(sim._make_flow(None)):
        raise CheckpointError(f"cannot checkpoint a simulation with a flow of its own ({type(sim.flow).__name__}): "
                              f"allowed is the scene's flow (Scene.flow = none, uniform, shear)")
    reg = sim._regulator
    if reg is not None and reg.source is not None:
        raise CheckpointError("cannot checkpoint a simulation with a regulator source (a Python callable): "
                              "allowed is set_regulator_source(None)")
    if reg is not None and reg.added is not None:
        raise CheckpointError("cannot checkpoint a simulation with an added tension pattern (a Python object): "
                              "allowed is set_added_tension(None)")
    try:
        state = sim.state_dict()
    except ValueError as e:                # a user term without config(): it would be lost on resume
        raise CheckpointError(f"cannot checkpoint this simulation to {path!r}: {e}") from None
    arrays = state["arrays"]
    scene_dict, tension = state["meta"]["scene"], state["meta"]["tension"]
    meta = {
        "format": FORMAT, "version": VERSION, "package_version": __version__,
        **state["meta"],
        "rng": None if rng is None else rng.bit_generator.state,
        "rng_kind": None if rng is None else type(rng.bit_generator).__name__,
    }
    meta["fingerprint"] = fingerprint(scene_dict, tension, arrays)
    meta["arrays"] = sorted(arrays)
    text = json.dumps(meta)
    try:
        sch.check(json.loads(text), HEADER, "header")          # never write what read() would refuse
    except sch.SchemaError as e:
        raise CheckpointError(f"cannot checkpoint this state to {path!r}: {e}") from None
    arrays["meta"] = np.array(text)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CheckpointError(f"cannot write checkpoint {path!r}: folder {folder!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)            # mkstemp's 0600 → the permissions of any new file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read(path):
    """The ``(meta, arrays)`` of the checkpoint at ``path``: its validated header and arrays.

    Raises :class:`CheckpointError` naming the file (and the field) if it is missing, not an
    ``.npz``, truncated or corrupt, not a cellenv checkpoint of a supported version, or if any
    field or array is out of range or disagrees with the rest.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise CheckpointError(f"{path!r} is a directory, not a checkpoint (.npz)")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path!r} does not exist") from None
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path!r}: {e.strerror or e}") from None
    if head != b"PK\x03\x04":
        raise CheckpointError(f"{path!r} is not a checkpoint: a cellenv checkpoint is an .npz (zip) file, "
                              f"this one starts with {head!r}")
    try:
        arrays = _read_npz(path)
    except Exception as e:                 # noqa: BLE001 - any failure to parse a file is the file's fault
        raise CheckpointError(f"{path!r} is not a readable checkpoint (truncated or corrupt .npz: "
                              f"{type(e).__name__}: {e})") from None
    raw = arrays.pop("meta", None)
    if raw is None or raw.shape != () or raw.dtype.kind != "U":
        raise CheckpointError(f"{path!r} is not a cellenv checkpoint (no JSON header)")
    try:
        meta = sch.parse_json(str(raw), "header", allow_nan=True)
        if not isinstance(meta, dict):
            raise sch.SchemaError("header", type(meta).__name__, "a JSON object")
        if meta.get("format") != FORMAT:
            raise CheckpointError(f"{path!r} is not a cellenv checkpoint (header.format {meta.get('format')!r})")
        if meta.get("version") not in (1, VERSION):
            raise CheckpointError(f"{path!r}: checkpoint version {meta.get('version')!r} is not supported "
                                  f"(allowed: 1, {VERSION})")
        sch.check(meta, HEADER, "header")
        if meta["version"] >= 2:
            missing = [k for k in _V2_KEYS if k not in meta]
            if missing:
                raise sch.SchemaError(f"header.{missing[0]}", "<missing>", "a required key of version 2")
        _check_arrays(meta, arrays)
        _scene(meta)
    except sch.SchemaError as e:
        raise CheckpointError(f"{path!r}: {e}") from None
    if meta["version"] >= 2:
        fp = fingerprint(meta["scene"], meta["tension"], arrays)
        for part in ("scene", "tension"):
            if fp[part] != meta["fingerprint"][part]:
                raise CheckpointError(f"{path!r}: header.{part} does not match the physics fingerprint "
                                      f"saved with the state (the header was edited or is corrupt)")
        from solver import __version__
        if meta["package_version"] != __version__:
            warnings.warn(f"{path}: written by cellenv {meta['package_version']}, this is {__version__}; "
                          f"the continuation may differ in the last bits", CheckpointVersionWarning, stacklevel=3)
    return meta, arrays


#: largest array a checkpoint member may hold [bytes] (a 10242-vertex run needs ~1 MB an array)
MAX_MEMBER_BYTES = 1 << 30


def _read_npz(path) -> dict:
    """The arrays of an ``.npz`` file, each member read whole first so that zip's CRC-32 is checked
    before numpy parses a byte of it (``np.load`` parses the header of a member before its CRC)."""
    arrays = {}
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if len(infos) > 256:
            raise ValueError(f"{len(infos)} members (a checkpoint has fewer than 64)")
        for info in infos:
            if info.file_size > MAX_MEMBER_BYTES:
                raise ValueError(f"member {info.filename} claims {info.file_size} bytes")
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if name in arrays:
                raise ValueError(f"member {info.filename} appears twice")
            arrays[name] = np.lib.format.read_array(io.BytesIO(zf.read(info)), allow_pickle=False)
    return arrays


def _check_arrays(meta, arrays):
    """Shapes, dtypes, finiteness and index ranges of the arrays the header implies."""
    def need(name, dtype_kind, shape=None, finite=True):
        if name not in arrays:
            raise sch.SchemaError(f"arrays.{name}", "<missing>", "present (the header needs it)")
        a = arrays[name]
        if a.dtype.kind != dtype_kind or a.dtype.itemsize != 8:
            raise sch.SchemaError(f"arrays.{name}", f"dtype {a.dtype}", f"{'float64' if dtype_kind == 'f' else 'int64'}")
        if shape is not None and (a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape))):
            raise sch.SchemaError(f"arrays.{name}", f"shape {a.shape}", f"shape {tuple('*' if s is None else s for s in shape)}")
        if finite and dtype_kind == "f" and not np.isfinite(a).all():
            raise sch.SchemaError(f"arrays.{name}", "<non-finite values>", "finite numbers")
        return a

    listed = meta.get("arrays")
    if listed is not None:
        for k in listed:
            if k not in arrays:
                raise sch.SchemaError(f"arrays.{k}", "<missing>", "present (header.arrays lists it)")
        extra = sorted(set(arrays) - set(listed))
        if extra:
            raise sch.SchemaError(f"arrays.{extra[0]}", "<present>", "only the arrays header.arrays lists")
    x = need("vertices", "f", (None, 3))
    n = x.shape[0]
    f = need("faces", "i", (None, 3))
    if n < 4 or f.shape[0] < 4 or f.min() < 0 or f.max() >= n:
        raise sch.SchemaError("arrays.faces", f"<{f.shape[0]} faces, indices {f.min()}..{f.max()}>",
                              f"at least 4 faces indexing the {n} vertices")
    hist = need("dt_history", "f", (None, 2))
    if len(hist) and not (hist[:, 1] > 0).all():
        raise sch.SchemaError("arrays.dt_history", "<dt <= 0>", "positive step sizes")
    if len(hist) > meta["step_count"]:
        raise sch.SchemaError("arrays.dt_history", f"<{len(hist)} steps>",
                              f"at most header.step_count = {meta['step_count']} steps")
    for k in ("v_prev", "v_prev2", "w_prev"):
        if k in arrays:
            need(k, "f", (n, 3))
    if "v_prev2" in arrays and "v_prev" not in arrays:
        raise sch.SchemaError("arrays.v_prev", "<missing>", "present whenever v_prev2 is")
    for j in range(3, 3 + OLDER_VELOCITIES_MAX):
        if f"v_prev{j}" in arrays:
            need(f"v_prev{j}", "f", (n, 3))
            if f"v_prev{j - 1}" not in arrays:
                raise sch.SchemaError(f"arrays.v_prev{j - 1}", "<missing>", f"present whenever v_prev{j} is")
    if meta.get("dt_prev") is not None and meta["scene"].get("dt_control", "fixed") != "fixed" \
            and "w_prev" not in arrays:
        raise sch.SchemaError("arrays.w_prev", "<missing>", "present whenever header.dt_prev is (adaptive dt)")
    if meta["step_count"] > 0 and meta.get("version", 1) >= 2 and "v_prev" not in arrays:
        raise sch.SchemaError("arrays.v_prev", "<missing>", "present after the first step")
    for k in ("stab_x", "stab_x_prev"):
        if k in arrays:
            need(k, "f", (n,))
    has_ref = [("stab_ref_" + k) in arrays for k in STABILIZER_REFERENCE_ARRAYS]
    if any(has_ref) or meta.get("stabilizer_reference") is not None:
        if meta.get("stabilizer_reference") is None:
            raise sch.SchemaError("header.stabilizer_reference", None, "present whenever arrays.stab_ref_* are")
        for k in STABILIZER_REFERENCE_ARRAYS:
            need("stab_ref_" + k, "f", (n, 3) if k in ("x", "normals") else (n,))
    if meta["scene"].get("regulator"):
        c = need("regulator_amount", "f", (n,))
        if not (c >= 0).all():
            raise sch.SchemaError("arrays.regulator_amount", "<negative amounts>", "amounts >= 0")
        if meta.get("dt_regulator") is None or "regulator_pending" not in meta:
            raise sch.SchemaError("header.dt_regulator", meta.get("dt_regulator"),
                                  "a positive limit and header.regulator_pending (Scene.regulator is on)")
        if meta["tension"] is not None:
            raise sch.SchemaError("header.tension", meta["tension"]["kind"], "null (the regulator sets the tension)")
    elif meta["tension"] is None:
        raise sch.SchemaError("header.tension", None, "a tension state (Scene.regulator is off)")
    t = None if meta["tension"] is None else meta["tension"]["kind"]
    if t == "polarized":
        d = need("tension_direction", "f", (3,))
        if abs(float(np.linalg.norm(d)) - 1.0) > 1e-12:
            raise sch.SchemaError("arrays.tension_direction", d.tolist(), "a unit vector")
    elif t == "vertex":
        need("tension_values", "f", (n,))
    summ = meta.get("dt_summary")
    if summ is not None:
        if summ["count"] != meta["step_count"]:
            raise sch.SchemaError("header.dt_summary.count", summ["count"],
                                  f"header.step_count = {meta['step_count']}")
        if summ["count"] and (summ["min"] is None or summ["max"] is None or summ["min"] > summ["max"]):
            raise sch.SchemaError("header.dt_summary", summ, "min <= max after a step")
        if summ["limit"] is not None and len(hist) > summ["limit"]:
            raise sch.SchemaError("arrays.dt_history", f"<{len(hist)} steps>", f"at most {summ['limit']} steps")
    if meta.get("topology_saved"):
        for k in TOPOLOGY_ARRAYS:
            need("topo_" + k, "i", None)
    if meta.get("halfedge") is not None:
        for k in HALFEDGE_ARRAYS:
            need("he_" + k, "f" if k in ("X", "fields") else "i", None)


def _saved_topology(meta, arrays, faces, n) -> Topology:
    """The saved edge tables, checked to be a renumbering of the tables ``faces`` implies."""
    canon = build_topology(faces, n)
    if not meta.get("topology_saved"):
        return canon
    t = {k: arrays["topo_" + k] for k in TOPOLOGY_ARRAYS}
    e = t["edges"]
    ok = (e.ndim == 2 and e.shape == canon.edges.shape and t["edge_opposite"].shape == e.shape
          and t["edge_faces"].shape == e.shape and t["edge_face_corner"].shape == e.shape
          and np.array_equal(t["neighbor_ptr"], canon.neighbor_ptr)
          and np.array_equal(t["neighbor_idx"], canon.neighbor_idx))
    if ok:
        order = np.lexsort((e[:, 1], e[:, 0]))
        ok = all(np.array_equal(t[k][order], getattr(canon, k))
                 for k in ("edges", "edge_opposite", "edge_faces", "edge_face_corner"))
    if not ok:
        raise sch.SchemaError("arrays.topo_edges", "<edge tables>", "the edges of arrays.faces")
    return Topology(n_vertices=n, faces=canon.faces, **{k: np.ascontiguousarray(v) for k, v in t.items()})


def _saved_halfedge(meta, arrays, faces, n):
    """The saved half-edge structure, its indices bounded and its faces those of the mesh."""
    a = {k: np.ascontiguousarray(arrays["he_" + k]) for k in HALFEDGE_ARRAYS}
    cap_v, cap_f, nh = a["vh"].shape[0], a["fh"].shape[0], a["hv"].shape[0]
    shapes_ok = (a["cnt"].shape == (6,) and all(a[k].ndim == 1 for k in ("hv", "hn", "hf", "vh", "val", "fh",
                                                                        "labels", "mark"))
                 and a["hn"].shape[0] == nh and a["hf"].shape[0] == nh and nh % 2 == 0
                 and a["val"].shape[0] == cap_v and a["labels"].shape[0] == cap_v and a["mark"].shape[0] == cap_v
                 and a["X"].shape == (cap_v, 3) and a["fields"].ndim == 2 and a["fields"].shape[0] == cap_v)
    if shapes_ok:
        c = a["cnt"]
        shapes_ok = (0 <= c[3] <= c[0] <= cap_v and 0 <= c[4] <= c[1] <= cap_f and 0 <= c[5] <= c[2] <= nh // 2
                     and a["hv"].min() >= -1 and a["hv"].max() < cap_v and a["hn"].min() >= -1
                     and a["hn"].max() < nh and a["hf"].min() >= -1 and a["hf"].max() < cap_f
                     and a["vh"].min() >= -1 and a["vh"].max() < nh and a["fh"].min() >= -1
                     and a["fh"].max() < nh and a["val"].min() >= 0 and a["val"].max() <= cap_v
                     and a["mark"].max() < 2 ** 62 and np.isfinite(a["X"]).all() and np.isfinite(a["fields"]).all())
    if not shapes_ok:
        raise sch.SchemaError("arrays.he_*", "<half-edge tables>", "consistent, in-range half-edge arrays")
    he = HalfEdgeMesh.__new__(HalfEdgeMesh)
    for k, v in a.items():
        setattr(he, k, v.copy())
    he.dirty = meta["halfedge"]["dirty"]
    if he.invariant_violation() is not None or he.n_vertices != n or he.n_faces != faces.shape[0]:
        raise sch.SchemaError("arrays.he_*", "<half-edge tables>", "a valid half-edge mesh of arrays.faces")
    probe = HalfEdgeMesh.__new__(HalfEdgeMesh)
    for k in HALFEDGE_ARRAYS:
        setattr(probe, k, getattr(he, k).copy())
    probe.dirty = he.dirty
    probe.compact()
    if not np.array_equal(probe.dense_arrays()[0], faces):
        raise sch.SchemaError("arrays.he_*", "<half-edge tables>", "the faces of arrays.faces")
    return he


def _scene(meta) -> Scene:
    d = meta["scene"]
    kinds = {f.name: f.default for f in dataclasses.fields(Scene)}
    unknown = sorted(set(d) - set(kinds))
    if unknown:
        raise sch.SchemaError(f"header.scene.{unknown[0]}", d[unknown[0]],
                              "a Scene field (" + ", ".join(kinds) + ")")
    try:
        return Scene(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    except (TypeError, ValueError) as e:
        raise sch.SchemaError("header.scene", "<scene>", f"a valid Scene ({e})") from None


def constructor_arguments(meta, arrays, path="checkpoint") -> dict:
    """Keyword arguments of ``Simulation(...)`` that rebuild the saved run's scene, mesh and tension."""
    try:
        scene = _scene(meta)
        x, faces = np.array(arrays["vertices"]), np.ascontiguousarray(arrays["faces"])
        mesh = Mesh.from_arrays(x, faces)
        if (scene.stepper == "semi-implicit") != ("stab_x" in arrays):
            raise sch.SchemaError("header.scene.stepper", scene.stepper, "the stepper the saved state was run with")
        mesh.__dict__["topology"] = _saved_topology(meta, arrays, mesh.faces, mesh.n_vertices)
    except sch.SchemaError as e:
        raise CheckpointError(f"{path!r}: {e}") from None
    except ValueError as e:            # MeshError: the saved mesh is not a valid surface
        raise CheckpointError(f"{path!r}: arrays.vertices/faces are not a valid mesh: {e}") from None
    tension = None if scene.regulator else _make_tension(meta["tension"], arrays)
    terms = []
    for j, config in enumerate(meta.get("terms", [])):
        try:
            terms.append(term_from_config(config))
        except ValueError as e:             # not registered here: never resume without the term
            raise CheckpointError(f"{path!r}: header.terms[{j}]: {e}") from None
    restore = {k: meta[k] for k in ("length_scale", "v_ref", "pi0", "dt_stability", "dt", "dt_max", "l_d")}
    if restore["v_ref"] is None:
        restore["v_ref"] = float("nan")
    override = meta["tension_on"] and not scene.has_tension and not scene.regulator   # a tension passed in
    summ = meta.get("dt_summary")
    limit = summ["limit"] if summ is not None else None
    return dict(scene=scene, mesh=mesh, tension=tension if override else None, check_stability=False,
                dt_history_limit=limit, terms=terms, _restore=restore)


def restore_state(sim, meta, arrays, path="checkpoint") -> None:
    """Put the saved time, step history, warm starts and controller memories into ``sim``, a
    simulation built from :func:`constructor_arguments` (:meth:`Simulation.load_state_dict`)."""
    if sim._regulator is None:
        sim.tension = _make_tension(meta["tension"], arrays)
    try:
        sim.load_state_dict({"meta": meta, "arrays": arrays})
    except sch.SchemaError as e:
        raise CheckpointError(f"{path!r}: {e}") from None


def saved_rng(meta) -> np.random.Generator | None:
    """The numpy ``Generator`` saved with the checkpoint (None if none was saved)."""
    if meta["rng"] is None:
        return None
    if meta["rng_kind"] not in BIT_GENERATORS:
        raise CheckpointError(f"header.rng_kind = {meta['rng_kind']!r} is invalid: allowed is one of "
                              f"{', '.join(BIT_GENERATORS)}")
    bitgen = getattr(np.random, meta["rng_kind"])()
    try:
        bitgen.state = meta["rng"]
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"header.rng is not a valid {meta['rng_kind']} state: {e}") from None
    return np.random.Generator(bitgen)
