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


def _readme_commands():
    """Every `cellenv ...` and `python examples/...` command in the README's bash blocks."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.splitlines():
            for part in line.split("#")[0].split("&&"):
                part = part.strip()
                if part.startswith("cellenv ") or part.startswith("python examples/"):
                    out.append(part)
    return out


COMMANDS = _readme_commands()


def test_readme_shows_the_journeys():
    assert any(c.startswith("cellenv run") for c in COMMANDS)
    assert any("train_ppo.py" in c for c in COMMANDS) and any("sweep.py" in c for c in COMMANDS)
    assert any(c.startswith("cellenv validate") for c in COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_is_valid(command):
    """cellenv commands parse with the real parser (and name real validation cases); example scripts
    exist and accept every flag the README gives them (checked against their --help)."""
    import shlex
    import subprocess
    import sys
    words = shlex.split(command)
    if words[0] == "cellenv":
        from solver.validation.registry import CASES, SLOW_CASES
        try:
            args = cli.build_parser().parse_args(words[1:])
        except SystemExit:
            pytest.fail(f"README command does not parse: {command}")
        if words[1] == "validate":
            assert set(args.cases or []) <= set(CASES) | set(SLOW_CASES), command
        return
    script = README.parent / words[1]
    assert script.is_file(), command
    help_text = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                               timeout=120, cwd=README.parent).stdout
    for flag in (w.split("=")[0] for w in words[2:] if w.startswith("--")):
        assert flag in help_text, f"{command}: {flag} is not an option of {words[1]}"
