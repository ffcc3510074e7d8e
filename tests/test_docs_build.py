"""The documentation builds with no warnings (Sphinx ``-W``), and it documents the public names.

Needs the ``docs`` extra (``pip install -e ".[docs]"``); without Sphinx, MyST or the theme the
test is skipped with the reason.  The build imports ``solver`` and ``cellenv`` from this
checkout (``docs/conf.py`` puts the repository first on ``sys.path``), so a renamed or removed
public function, a broken docstring or a dangling page fails here.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

_MISSING = [m for m in ("sphinx", "myst_parser", "furo") if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"the docs extra is not installed (missing: "
                                f"{', '.join(_MISSING)}); pip install -e '.[docs]'")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("html")
    doctrees = tmp_path_factory.mktemp("doctrees")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-E", "-q", "-b", "html",
                           "-d", str(doctrees), str(DOCS), str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"sphinx -W failed:\n{proc.stdout}\n{proc.stderr}"
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr
    return out


def test_every_page_is_built(built):
    sources = sorted(p.relative_to(DOCS).with_suffix(".html") for p in DOCS.rglob("*.md")
                     if "_build" not in p.parts)
    assert sources, "no Markdown pages under docs/"
    missing = [str(s) for s in sources if not (built / s).is_file()]
    assert not missing, f"pages not built: {missing}"


def test_theory_pages_render_their_math(built):
    for page, n_min in (("theory/model.html", 300), ("theory/numerics.html", 100)):
        html = (built / page).read_text(encoding="utf-8")
        assert html.count('class="math') >= n_min, page
        # the closed forms the validation uses are on the model page
    model = (built / "theory/model.html").read_text(encoding="utf-8")
    for heading in ("4a. Planar Poiseuille", "4b. Migration speed", "4c.1 Rotation rate",
                    "4c.3 Deformation scale", "4d.3 The virial", "4e. Shape-mode relaxation"):
        assert heading in model, heading


def test_api_reference_documents_the_public_names(built):
    import solver

    api = (built / "api/solver.html").read_text(encoding="utf-8")
    for name in ("Scene", "Simulation", "preset", "icosphere", "icosphere_by_edge_length", "periodic_patch",
                 "Mesh", "PolarizedTension", "UniformTension", "VertexTension", "ShearFlow", "UniformFlow",
                 "CallableFlow", "NoFlow", "SolverError", "MeshError", "OscillationError", "StabilityWarning"):
        assert name in solver.__all__, name
        assert f'id="solver.{name}"' in api, f"solver.{name} is not in the API reference"
    env_api = (built / "api/cellenv.html").read_text(encoding="utf-8")
    for anchor in ("cellenv.envs.cell_migration.CellMigrationEnv", "cellenv.envs.actions.make_codec",
                   "cellenv.recording.Recorder", "cellenv.recording.RecordTrajectory",
                   "cellenv.recording.load_trajectory"):
        assert f'id="{anchor}"' in env_api, anchor


def test_cli_page_shows_the_real_help(built):
    from cellenv.cli import build_parser

    cli = (built / "api/cli.html").read_text(encoding="utf-8")
    parser = build_parser()
    subcommands = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"][0].choices
    for name in subcommands:
        assert f"{parser.prog} {name}" in cli, name
