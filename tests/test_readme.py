"""The README's Python snippets run as written (after a short version of the main job)."""
import re
import textwrap
from pathlib import Path

import pytest

from cellenv import cli

README = Path(__file__).resolve().parents[1] / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder holding `runs/demo` from `cellenv run migration --out runs/demo` (shortened)."""
    d = tmp_path_factory.mktemp("readme")
    assert cli.main(["run", "migration", "--out", str(d / "runs" / "demo"), "--steps", "40", "--quiet"]) == 0
    return d


def test_readme_has_python_snippets():
    assert len(SNIPPETS) >= 3


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_readme_snippet_runs(index, workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    code = textwrap.dedent(SNIPPETS[index])          # snippets inside list items are indented
    exec(compile(code, f"README.md snippet {index}", "exec"), {"__name__": "__readme__"})
