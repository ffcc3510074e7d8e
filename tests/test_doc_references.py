"""Every reference to a Markdown file resolves: the file exists and the cited section exists.

The code, the README and the docs cite the theory manual as ``docs/theory/model.md §4b`` (or a
range ``§2.4–2.5``, or a list ``§1.5, §5``).  For every git-tracked ``.py``, ``.md`` and
``.toml`` file this test finds each mention of a ``*.md`` file, resolves it (relative to the
citing file, then to the repository root, then, for a bare file name, by name anywhere in the
repository) and checks that every cited section number is the number of a heading there
(``## 4. Closed forms``, ``### 4c.1 Rotation rate``).  It also checks that no tracked file
points at design material outside the repository, and that every ``.py`` path named in the
docs (``.md``), in ``.toml`` files and in the docstrings and comments of the code
(``solver/stepping/integrate.py``, ``examples/sweep.py``) names a file that exists: relative to
the citing file or the repository root, or, for a bare name, anywhere in the repository.
"""
from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCANNED = (".py", ".md", ".toml")
# built from pieces so that this file does not contain what it forbids
FORBIDDEN = ("../" + "shared", "shared" + "/design")

_NUM = r"[0-9][0-9A-Za-z]*(?:\.[0-9A-Za-z]+)*"
CITATION = re.compile(
    r"(?<![\w/.-])(?P<file>(?:[\w.-]+/)*[\w-][\w.-]*\.md)(?![\w/-])"
    r"(?P<sections>(?:\s*(?:,|and)?\s*§\s*" + _NUM + r"(?:\s*[–-]\s*" + _NUM + r")?)*)")
SECTION = re.compile(r"§\s*(?P<a>" + _NUM + r")(?:\s*[–-]\s*(?P<b>" + _NUM + r"))?")
#: a mention of a Python file: ``solver/stepping/integrate.py``, ``presets.py``
PY_PATH = re.compile(r"(?<![\w/.-])(?P<file>(?:[\w.-]+/)*[\w-][\w-]*\.py)(?![\w/-])")
#: placeholders such as ``examples/NAME.py`` are not paths
PY_PLACEHOLDER = re.compile(r"(?:^|/)[A-Z][A-Z0-9_]*\.py$")
HEADING = re.compile(r"^#{1,6}\s+(?P<num>[0-9][0-9A-Za-z]*(?:\.[0-9A-Za-z]+)*)\.?(?:\s|$)")


def tracked_files(root: Path = ROOT) -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
        names = [n for n in out.decode("utf-8", "replace").split("\0") if n]
    except (OSError, subprocess.CalledProcessError):       # not a git checkout: walk the tree
        names = []
        for d, dirs, files in os.walk(root):
            dirs[:] = [x for x in dirs if not x.startswith(".") and x not in ("_build", "__pycache__")]
            names += [str(Path(d, f).relative_to(root)) for f in files]
    return [root / n for n in names if (root / n).is_file()]


def headings(md: Path) -> set[str]:
    nums, fenced = set(), False
    for line in md.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
        elif not fenced and (m := HEADING.match(line)):
            nums.add(m.group("num"))
    return nums


def resolve(name: str, citing: Path, root: Path, by_basename: dict[str, list[Path]]) -> Path | None:
    for base in (citing.parent, root):
        p = (base / name).resolve()
        if p.is_file() and (p == root or root in p.parents):
            return p
    if "/" not in name and len(by_basename.get(name, ())) >= 1:
        return by_basename[name][0]
    return None


def prose_of_python(text: str) -> list[tuple[int, str]]:
    """(first line, text) of every docstring and comment of a Python source (where paths are prose)."""
    out = []
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return [(1, text)]
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                out.append((first.lineno, first.value.value))
    try:
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT:
                out.append((tok.start[0], tok.string))
    except (tokenize.TokenError, IndentationError):
        pass
    return out


def python_path_problems(f: Path, text: str, root: Path, by_name: dict[str, list[Path]]) -> list[str]:
    """Mentions of ``.py`` files (in a docs page, or a Python file's docstrings and comments) that
    name no file of the repository."""
    rel = f.relative_to(root)
    chunks = prose_of_python(text) if f.suffix == ".py" else [(1, text)]
    problems = []
    for first_line, chunk in chunks:
        for m in PY_PATH.finditer(chunk):
            name = m.group("file")
            if PY_PLACEHOLDER.search(name):
                continue
            found = any((b / name).resolve().is_file() for b in (f.parent, root))
            if not found and "/" not in name:
                found = name in by_name
            if not found:
                line = first_line + chunk[:m.start()].count("\n")
                problems.append(f"{rel}:{line}: names {name}, which is not in the repository")
    return problems


def find_problems(root: Path = ROOT) -> list[str]:
    files = tracked_files(root)
    md_files = [f for f in files if f.suffix == ".md"]
    by_basename: dict[str, list[Path]] = {}
    for f in sorted(md_files):
        by_basename.setdefault(f.name, []).append(f.resolve())
    heading_cache: dict[Path, set[str]] = {}
    py_names = {f.name for f in files}
    problems = []
    for f in files:
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        rel = f.relative_to(root)
        for needle in FORBIDDEN:
            if needle in text:
                line = text[:text.index(needle)].count("\n") + 1
                problems.append(f"{rel}:{line}: mentions {needle!r} (material outside the repository)")
        if f.suffix not in SCANNED:
            continue
        if f.resolve() != Path(__file__).resolve():        # this file names made-up files on purpose
            problems += python_path_problems(f, text, root.resolve(), py_names)
        for m in CITATION.finditer(text):
            line = text[:m.start()].count("\n") + 1
            name = m.group("file")
            target = resolve(name, f, root.resolve(), by_basename)
            if target is None:
                problems.append(f"{rel}:{line}: cites {name}, which is not in the repository")
                continue
            if not m.group("sections"):
                continue
            nums = heading_cache.setdefault(target, headings(target))
            for s in SECTION.finditer(m.group("sections")):
                for sec in (s.group("a"), s.group("b")):
                    if sec and sec.rstrip(".") not in nums:
                        problems.append(f"{rel}:{line}: cites {name} §{sec.rstrip('.')}, but "
                                        f"{target.relative_to(root.resolve())} has no heading numbered "
                                        f"{sec.rstrip('.')}")
    return problems


def test_every_markdown_reference_resolves():
    problems = find_problems()
    assert not problems, "dangling references:\n" + "\n".join(problems)


def test_the_checker_catches_dangling_references(tmp_path):
    """The checker itself: a good citation passes, a missing file, a missing section and a
    reference to outside material are each reported."""
    md = ".m" + "d"                              # file names are built so this file cites nothing
    theory, gone, other = f"docs/theory{md}", f"gone{md}", f"docs/other{md}"
    (tmp_path / "docs").mkdir()
    (tmp_path / theory).write_text("# Theory\n\n## 4. Closed forms\n\n### 4c.1 Rotation\n\n"
                                   "```\n## 9. inside a code fence\n```\n", encoding="utf-8")
    (tmp_path / "good.py").write_text(f'"""See {theory} §4 and {theory} §4c.1–4,\n'
                                      f'{theory} §4c.1, §4."""\n', encoding="utf-8")
    (tmp_path / "bad.py").write_text(f'"""{theory} §5, {theory} §9, {gone} §1, {other}\n'
                                     f'and {FORBIDDEN[1]}/x."""\n', encoding="utf-8")
    py = ".p" + "y"
    (tmp_path / "pkg").mkdir()
    (tmp_path / f"pkg/real{py}").write_text('"""Real."""\n', encoding="utf-8")
    (tmp_path / f"uses{py}").write_text(f'"""See pkg/real{py}, real{py} and examples/NAME{py}."""\n'
                                        f'x = "pkg/gone{py}"  # but pkg/stale{py} is a comment\n',
                                        encoding="utf-8")
    problems = find_problems(tmp_path)           # not a git checkout: the tree is walked
    text = "\n".join(problems)
    assert f"uses{py}:2: names pkg/stale{py}" in text      # a stale path in a comment is found
    assert f"gone{py}" not in text and "NAME" not in text and f"names pkg/real{py}" not in text
    problems = [p for p in problems if not p.startswith(f"uses{py}")]
    text = "\n".join(problems)
    assert "good.py" not in text, text
    assert f"bad.py:1: cites {theory} §5" in text
    assert f"bad.py:1: cites {theory} §9" in text            # a heading inside a code fence does not count
    assert f"bad.py:1: cites {gone}, which is not in the repository" in text
    assert f"bad.py:1: cites {other}, which is not in the repository" in text
    assert "bad.py:2: mentions" in text
    assert len(problems) == 5, text
