"""Examples write under ``runs/`` of the current directory (or where ``--out`` says), never into the
repository: running them from another directory leaves ``git status`` of the checkout unchanged."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from test_examples import EXAMPLES, REPO, is_png, ok, run_example

#: a default output path that points into the repository's docs/ (the tracked pictures live there)
DOCS_DEFAULT = re.compile(r"""default\s*=\s*(?:os\.path\.join\([^)]*["']docs["']|["'](?:\.\./)*docs(?:/[^"']*)?["'])""")


def _status() -> str | None:
    if shutil.which("git") is None:
        return None
    r = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=REPO,
                       capture_output=True, text=True)
    return r.stdout if r.returncode == 0 else None


@pytest.mark.parametrize("script", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_no_example_defaults_to_writing_into_docs(script):
    text = (EXAMPLES / script).read_text(encoding="utf-8")
    hits = [m.group(0) for m in DOCS_DEFAULT.finditer(text)]
    assert not hits, f"{script}: default output inside the repository's docs/: {hits}"


@pytest.mark.parametrize("script, args, produced", [
    ("self_polarization.py", ["--t-end", "5", "--size", "32"], "runs/self-polarization/self-polarization.png"),
    ("record_run.py", ["--t-end", "1", "--level", "1"], "runs/example/run.mcap"),
    ("readme_figure.py", [], "runs/figure/cell-migration.png"),         # the README picture's script
])
def test_an_example_run_from_another_directory_leaves_the_checkout_clean(script, args, produced, tmp_path):
    before = _status()
    ok(run_example(script, *args, cwd=tmp_path))
    out = tmp_path / produced
    assert out.is_file(), f"{script} did not write {produced} under the current directory"
    if out.suffix == ".png":
        assert is_png(out)
    after = _status()
    if before is not None:
        assert after == before, f"{script} changed the checkout:\n{after}"
