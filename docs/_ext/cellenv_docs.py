"""Sphinx extension for the cellenv docs: render a command line's ``--help`` at build time.

``cli-help`` takes ``module:function`` of a function returning an :class:`argparse.ArgumentParser`
and emits the help of the parser and of every sub-command as literal blocks, so the page cannot
drift from the real command line (a renamed option or sub-command changes the page; a moved
parser breaks the build).
"""
from __future__ import annotations

import argparse
import importlib

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


def _walk(parser: argparse.ArgumentParser, prefix: str):
    yield prefix, parser.format_help()
    for action in parser._actions:                       # argparse has no public sub-parser API
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{prefix} {name}")


class CliHelp(SphinxDirective):
    required_arguments = 1
    has_content = False

    def run(self):
        target = self.arguments[0]
        module_name, _, func_name = target.partition(":")
        try:
            parser = getattr(importlib.import_module(module_name), func_name)()
        except Exception as e:  # noqa: BLE001 - report any failure as a build error
            raise self.error(f"cli-help: cannot build the parser {target!r}: {e}") from e
        out = []
        for command, text in _walk(parser, parser.prog):
            out.append(nodes.rubric(text=command))
            out.append(nodes.literal_block(text, text))
        return out


# --------------------------------------------------------------------------------------------
# Docstring markup fixes applied at build time (the source docstrings stay plain text)
# --------------------------------------------------------------------------------------------

import re  # noqa: E402

_LITERAL = re.compile(r"``.*?``")
_SECTION_HEADERS = {"Parameters", "Returns", "Yields", "Raises", "Attributes", "Other Parameters",
                    "Keyword Arguments", "Warns", "Receives"}


def _escape_bars(line: str) -> str:
    """``|v|`` (an absolute value in prose) is rST substitution syntax: escape the bars, except
    inside ``literal`` spans and on table or line-block lines."""
    stripped = line.lstrip()
    if not stripped or stripped[0] in "|+" or "|" not in line:
        return line
    out, pos = [], 0
    for m in _LITERAL.finditer(line):
        out.append(line[pos:m.start()].replace("|", r"\|"))
        out.append(m.group(0))
        pos = m.end()
    out.append(line[pos:].replace("|", r"\|"))
    return "".join(out)


def _close_numpy_sections(lines: list[str]) -> list[str]:
    """Free text after a numpy ``Parameters``-type section (an unindented paragraph following
    a blank line) would be parsed as more entries of that section: give it a ``Notes`` header."""
    out: list[str] = []
    in_section = False
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() in _SECTION_HEADERS and set(nxt.strip()) == {"-"}:
            in_section = True
            out += [line, nxt]
            i += 2
            continue
        if set(line.strip()) == {"-"} and out and out[-1].strip():
            in_section = False          # another section header (its title is out[-1])
        if (in_section and line and not line[0].isspace() and out and not out[-1].strip()
                and " : " not in line and not (set(nxt.strip()) == {"-"})
                and not re.match(r"^[A-Za-z_][\w, *]*$", line.strip())):
            out += ["Notes", "-----"]
            in_section = False
        out.append(line)
        i += 1
    return out


def _fix_docstring(app, what, name, obj, options, lines):
    fixed = _close_numpy_sections([_escape_bars(line) for line in lines])
    lines[:] = fixed


def _setup_docstring_fixes(app):
    # before napoleon (priority 500) turns numpy sections into rST fields
    app.connect("autodoc-process-docstring", _fix_docstring, priority=400)


def setup(app):
    app.add_directive("cli-help", CliHelp)
    _setup_docstring_fixes(app)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
