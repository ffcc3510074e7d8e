"""The README and the docs agree with the code and with each other (#26): the lists they give are the
code's lists (validation cases, presets, environments, subcommands), the path is called by its colour,
and the pictures the docs show are never an example's default output."""
from __future__ import annotations

import re
from pathlib import Path

import gymnasium
import pytest

import cellenv  # noqa: F401  (registers the envs)
from solver.scene import PRESETS
from solver.validation.registry import CASES, SLOW_CASES

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = [README] + sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts)
ENV_IDS = sorted(k for k, s in gymnasium.registry.items() if str(s.entry_point).startswith("cellenv."))


def test_the_check_guide_lists_every_validation_case():
    text = (DOCS / "guide" / "check.md").read_text()
    missing = [c for c in list(CASES) + list(SLOW_CASES) if f"`{c}`" not in text]
    assert not missing, f"docs/guide/check.md does not list {missing}"


def test_every_preset_list_names_every_preset():
    for page in (README, DOCS / "guide" / "simulate.md", DOCS / "theory" / "model.md"):
        text = page.read_text()
        missing = [n for n in PRESETS if f"`{n}`" not in text]
        assert not missing, f"{page.relative_to(ROOT)} leaves out the presets {missing}"


@pytest.mark.parametrize("page", [README, DOCS / "index.md"], ids=["README", "index"])
def test_the_front_pages_name_every_environment(page):
    text = page.read_text()
    assert "the Gymnasium environment " not in text                # there are several
    missing = [e for e in ENV_IDS if e.split("/")[-1] not in text]
    assert not missing, f"{page.relative_to(ROOT)} does not name {missing}"


def test_the_centroid_path_is_called_by_its_colour():
    for page in PAGES:
        text = " ".join(page.read_text().split())
        assert not re.search(r"yellow (line|path)", text), f"{page.relative_to(ROOT)} calls the path yellow"
    assert "magenta line is the centroid's path" in " ".join((DOCS / "guide" / "recordings.md").read_text().split())


def test_the_top_level_help_names_every_subcommand():
    from cellenv import cli
    import argparse
    parser = cli.build_parser()
    names = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)][0].choices
    first = cli.__doc__.splitlines()[0]
    assert all(n in first for n in names), first


def test_readme_links_resolve_to_files():
    for target in re.findall(r"\]\(([^)#]+)\)", README.read_text()):
        if "://" in target:
            continue
        assert (ROOT / target).exists(), f"README links to {target}, which does not exist"


def test_the_version_is_one_and_has_a_changelog_entry():
    import tomllib

    import solver
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert version == solver.__version__ == cellenv.__version__
    assert re.search(rf"^## {re.escape(version)}\b", (ROOT / "CHANGELOG.md").read_text(), flags=re.M)
