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

_MISSING = [m for m in ("sphinx", "myst_parser", "furo", "sphinx-mathjax-offline") if importlib.util.find_spec(m) is None]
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


_EXTERNAL = r"""(?:[a-zA-Z][a-zA-Z0-9+.-]*:)?//"""        # http://, https://, protocol-relative //


def _loaded_resources(html: str) -> list[str]:
    """What a page makes the browser fetch on its own: script sources, style sheets and other
    <link> resources (preloads, icons, fonts), and CSS url(...) / @import in inline styles; plain
    <a href> links are not loaded."""
    import re
    found = re.findall(r"""<script\b[^>]*\bsrc\s*=\s*["']?([^"'\s>]+)""", html, flags=re.I)
    for tag in re.findall(r"<link\b[^>]*>", html, flags=re.I):
        rel = re.search(r"""\brel\s*=\s*["']?([^"'>]+)""", tag, flags=re.I)
        if rel and not set(rel.group(1).lower().split()) & {"stylesheet", "preload", "modulepreload", "icon",
                                                             "prefetch", "preconnect", "dns-prefetch", "manifest"}:
            continue
        href = re.search(r"""\bhref\s*=\s*["']?([^"'\s>]+)""", tag, flags=re.I)
        if href:
            found.append(href.group(1))
    for style in re.findall(r"<style\b[^>]*>(.*?)</style>", html, flags=re.I | re.S):
        found += re.findall(r"""url\(\s*["']?([^"')\s]+)""", style) + re.findall(r"""@import\s+["']([^"']+)""", style)
    return found


def test_no_page_loads_anything_from_another_host(built):
    """The docs must render offline: every script, style sheet and font a built page (or a style sheet
    it ships) loads is a file of the site itself — the math too (MathJax is bundled)."""
    import re
    offenders = []
    for page in sorted(built.rglob("*.html")):
        for url in _loaded_resources(page.read_text(encoding="utf-8", errors="replace")):
            if re.match(_EXTERNAL, url):
                offenders.append(f"{page.relative_to(built)}: {url}")
    for css in sorted(built.rglob("*.css")):
        text = css.read_text(encoding="utf-8", errors="replace")
        for url in re.findall(r"""url\(\s*["']?([^"')\s]+)""", text) + re.findall(r"""@import\s+["']([^"']+)""", text):
            if re.match(_EXTERNAL, url):
                offenders.append(f"{css.relative_to(built)}: {url}")
    assert not offenders, "resources from another host:\n" + "\n".join(offenders)
    model = (built / "theory/model.html").read_text(encoding="utf-8")
    scripts = re.findall(r"""<script\b[^>]*\bsrc\s*=\s*["']?([^"'\s>]+)""", model)
    mathjax = [s for s in scripts if "mathjax" in s.lower()]
    assert mathjax, "the theory page loads no MathJax: its formulas would show as raw TeX"
    for src in mathjax:
        assert (built / "theory" / src.split("?")[0]).resolve().is_file(), f"{src} is not in the built site"


def test_the_resource_check_catches_remote_scripts_and_styles():
    page = ('<script src="https://cdn.example.org/mathjax.js"></script><script src="../_static/a.js"></script>'
            '<link rel="stylesheet" href="//fonts.example.org/x.css"><a href="https://example.org/">a link</a>'
            '<style>@import "http://example.org/y.css"; .m{background:url(_static/z.png)}</style>')
    import re
    remote = [u for u in _loaded_resources(page) if re.match(_EXTERNAL, u)]
    assert remote == ["https://cdn.example.org/mathjax.js", "//fonts.example.org/x.css", "http://example.org/y.css"]
