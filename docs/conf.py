"""Sphinx configuration of the cellenv documentation.

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (the ``docs`` extra
installs what is needed: ``pip install -e ".[docs]"``).  Pages are Markdown (MyST, with
``$...$`` / ``$$...$$`` math, typeset by a MathJax bundled with the docs: no network needed); the API reference is generated from the numpy-style docstrings
by autodoc + napoleon, so a renamed or removed public name breaks the build.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# document the tree these docs belong to, not whatever copy of the packages is installed
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent / "_ext"))
# importing the packages must not start thread pools or touch the user's numba configuration
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

project = "cellenv"
author = "the cellenv authors"
copyright = "the cellenv authors"

import solver  # noqa: E402

release = version = solver.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    # MathJax 3 bundled in the wheel and copied into _static/mathjax/: the math renders without a
    # network (Sphinx's default loads MathJax from a CDN); tests/test_docs_build.py checks that no page
    # loads a script or style sheet from another host
    "sphinx-mathjax-offline",
    "cellenv_docs",          # docs/_ext/cellenv_docs.py: the command-line help directive
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "_ext", "Thumbs.db", ".DS_Store"]

# --- MyST ----------------------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 4          # "index.md#references"-style links to headings
myst_dmath_double_inline = True

# --- autodoc / napoleon ---------------------------------------------------------------------------
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_class_signature = "separated"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_preprocess_types = False
napoleon_use_ivar = True
# type names in docstrings are prose ("(N, 3) float64"), not cross-references
nitpicky = False

# --- HTML -----------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"cellenv {release}"
html_static_path: list[str] = []
html_show_sourcelink = False
autodoc_inherit_docstrings = False   # gymnasium.Env's Google-style docstrings are not ours
