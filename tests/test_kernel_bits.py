"""The solver kernels keep their bits: runs through every kernel path (tests/bitwise_cases.py) give the
fingerprints recorded from the code before the per-vertex friction API (ζ = ξA) and the kernel bundles.

A case may list more than one accepted fingerprint: that code's multigrid gave different bits in a process
that compiled its kernels (cold numba cache) than in one that loaded them from the cache (fastmath
contraction across a call that LLVM can inline only when it has the callee's IR); both are recorded.
The remesh cases have a second fingerprint for the same reason: a process that first compiles the remesh
kernels next to walls (tests/test_adhesion.py runs before this file) caches a build whose no-wall remesh
pass rounds differently from one compiled alone; the same variant shows in the ShapeControl episode's
info and arrays digests (tests/test_env_bit_identity.py, ``variants``)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

import bitwise_cases as cases

RECORD = json.loads((Path(__file__).parent / "data" / "kernel_bits.json").read_text())


@pytest.fixture(scope="module")
def same_rounding():
    if cases.probe() != RECORD["probe"]:
        pytest.skip("this CPU / numba rounds the untouched face pass differently from the machine that recorded "
                    "tests/data/kernel_bits.json: its fingerprints do not apply here")


@pytest.mark.parametrize("name", sorted(RECORD["cases"]))
def test_kernel_path_gives_the_recorded_bits(name, same_rounding):
    groups = {"solve": [k for k in RECORD["cases"] if k.startswith("solve")],
              "stabilizer": [k for k in RECORD["cases"] if k.startswith("stabilizer")]}
    group = next((g for g, ks in groups.items() if name in ks), None)
    got = _group_fingerprints(group) if group else cases.fingerprints([name])
    assert got[name] in RECORD["cases"][name]


_cache: dict = {}


def _group_fingerprints(group):
    if group not in _cache:
        _cache[group] = cases.fingerprints([k for k in RECORD["cases"] if k.startswith(group)])
    return _cache[group]
