"""The README's Python snippets run as written (after a short version of the main job), and every
command it shows is valid; the same holds for the docs pages that took over the README's detail
(the guides and the performance page), so that no command lost its test when it moved."""
import functools
import re
import textwrap
from pathlib import Path

import pytest

from cellenv import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: pages whose snippets and commands were the README's before it was cut to its essentials
MOVED = [ROOT / p for p in ("docs/guide/recordings.md", "docs/guide/data-safety.md", "docs/guide/learn.md",
                            "docs/guide/task-results.md", "docs/guide/simulate.md",
                            "docs/guide/self-polarization.md", "docs/guide/validation-results.md",
                            "docs/performance.md")]
PAGES = [README] + [p for p in MOVED if p.is_file()]
SNIPPETS = [(page, code) for page in PAGES
            for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)]
README_SNIPPETS = [code for page, code in SNIPPETS if page == README]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder holding `runs/demo` from `cellenv run migration --out runs/demo` (shortened)."""
    d = tmp_path_factory.mktemp("readme")
    assert cli.main(["run", "migration", "--out", str(d / "runs" / "demo"), "--steps", "40", "--quiet"]) == 0
    return d


def test_readme_has_python_snippets():
    assert len(README_SNIPPETS) >= 3


def test_readme_is_short():
    assert len(README.read_text().splitlines()) <= 400


@pytest.mark.parametrize("index", range(len(SNIPPETS)),
                         ids=[f"{p.relative_to(ROOT)}-{i}" for i, (p, _) in enumerate(SNIPPETS)])
def test_readme_snippet_runs(index, workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    page, code = SNIPPETS[index]
    code = textwrap.dedent(code)                     # snippets inside list items are indented
    exec(compile(code, f"{page.name} snippet {index}", "exec"), {"__name__": "__readme__"})


_RUNNABLE = ("cellenv ", "python examples/", "python -m cellenv")
#: an inline command with a placeholder (DIR, FILE, CASE ...), an ellipsis or optional parts is a usage
#: line, not a command to run
_PLACEHOLDER = re.compile(r"\b[A-Z][A-Z0-9_]+\b|\.\.\.|\[")


def _commands(page: Path):
    """Every `cellenv ...`, `python examples/...` and `python -m cellenv...` command of a page: the
    lines of its bash blocks, and inline code spans that are whole commands (a subcommand and at
    least one argument, no placeholder)."""
    text = page.read_text()
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            for part in line.split("#")[0].split("&&"):
                part = part.strip()
                if part.startswith(_RUNNABLE):
                    out.append(part)
    return out


def _inline_commands(page: Path):
    """Inline code spans that name a command with options (`cellenv replay --verify`): a mention
    in prose, not always a whole command line, so only its subcommand and options are checked."""
    prose = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    spans = (s.strip() for s in re.findall(r"`([^`\n]+)`", prose))
    return [s for s in spans if s.startswith(_RUNNABLE) and len(s.split()) >= 2]


COMMANDS = sorted({c for page in PAGES for c in _commands(page)})
INLINE = sorted({c for page in PAGES for c in _inline_commands(page)} - set(COMMANDS))
README_COMMANDS = _commands(README)


@functools.lru_cache(maxsize=None)
def _help_text(*words) -> str:
    import subprocess
    import sys
    return subprocess.run([sys.executable, *words, "--help"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT).stdout


def test_readme_shows_the_journeys():
    assert any(c.startswith("cellenv run") for c in README_COMMANDS)
    assert any("train_ppo.py" in c for c in README_COMMANDS) and any("sweep.py" in c for c in README_COMMANDS)
    assert any(c.startswith("cellenv validate") for c in README_COMMANDS)
    assert any("steer_to_target.py" in c for c in README_COMMANDS)
    text = README.read_text()
    assert "pip install -e . && cellenv run migration --out runs/demo" in text
    assert 'pip install -e ".[test,rl,docs]" && python -m pytest' in text


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_is_valid(command):
    """cellenv commands parse with the real parser (and name real validation cases); example scripts
    exist and accept every flag the README gives them (checked against their --help)."""
    import shlex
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
    if words[1] == "-m":
        import importlib.util
        assert importlib.util.find_spec(words[2]) is not None, command
        help_text, name = _help_text("-m", words[2]), words[2]
        rest = words[3:]
    else:
        script = ROOT / words[1]
        assert script.is_file(), command
        help_text, name, rest = _help_text(str(script)), words[1], words[2:]
    words = [name, name] + rest
    for flag in (w.split("=")[0] for w in words[2:] if w.startswith("--")):
        assert flag in help_text, f"{command}: {flag} is not an option of {name}"


def _subparser(parser, names):
    """The (sub)parser that `cellenv NAME [NAME ...]` reaches, and the words left after it."""
    import argparse
    words = list(names)
    while words:
        sub = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not sub or words[0] not in sub[0].choices:
            break
        parser = sub[0].choices[words.pop(0)]
    return parser, words


@pytest.mark.parametrize("command", INLINE)
def test_inline_command_names_real_options(command):
    """A command named in prose (`cellenv replay --verify`, `python examples/sweep.py --dask local`)
    names a real subcommand or script and only options it has."""
    import shlex
    words = shlex.split(command.replace("...", ""))
    flags = [f for w in words if w.startswith("--") for f in w.split("=")[0].split("/")]   # --set/--t-end
    if words[0] == "cellenv":
        parser, rest = _subparser(cli.build_parser(), words[1:])
        assert parser.prog != "cellenv" or not rest or rest[0].startswith("-"), f"{command}: no such subcommand"
        known = {o for a in parser._actions for o in a.option_strings}
    elif words[1] == "-m":
        import importlib.util
        assert importlib.util.find_spec(words[2]) is not None, command
        known = set(re.findall(r"--[\w-]+", _help_text("-m", words[2])))
    else:
        assert (ROOT / words[1]).is_file(), command
        known = set(re.findall(r"--[\w-]+", _help_text(str(ROOT / words[1]))))
    unknown = [f for f in flags if f not in known]
    assert not unknown, f"{command}: {unknown} are not options"
