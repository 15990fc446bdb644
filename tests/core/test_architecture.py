"""The layout rules of docs/architecture.md, checked on the source tree: commands are thin and
nothing imports them, every stage says what it takes and gives, and the page matches the tree."""
import ast
import re

import pytest
from conftest import ROOT

from smashg_torch.__main__ import COMMANDS

PKG = ROOT / "smashg_torch"
COMMAND_NAMES = {name for name, _ in COMMANDS}
MAX_COMMAND_LINES = 110  # "about a hundred"


def command_modules():
    """Top-level modules that are run as ``python -m smashg_torch.<name>``."""
    out = set()
    for path in PKG.glob("*.py"):
        text = path.read_text()
        if path.name != "__main__.py" and 'if __name__ == "__main__":' in text:
            out.add(path.stem)
    return out


def imported_modules(path):
    """Absolute names of the smashg_torch modules ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1]) if rel.parts[0] == "smashg_torch" else []
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    return {n for n in names if n.startswith("smashg_torch")}


def test_the_listing_names_every_command_and_only_commands():
    assert command_modules() == COMMAND_NAMES


@pytest.mark.parametrize("name", sorted(COMMAND_NAMES))
def test_commands_only_parse_and_call_the_library(name):
    lines = len((PKG / f"{name}.py").read_text().splitlines())
    assert lines <= MAX_COMMAND_LINES, f"{name}.py has {lines} lines"


def test_no_library_module_or_experiment_imports_a_command():
    offenders = []
    sources = [p for p in PKG.rglob("*.py") if p.name != "__main__.py"] + sorted((ROOT / "experiments").glob("*.py"))
    for path in sources:
        for mod in imported_modules(path):
            parts = mod.split(".")
            if len(parts) >= 2 and parts[1] in COMMAND_NAMES and path.stem != parts[1]:
                offenders.append(f"{path.relative_to(ROOT)} imports {mod}")
    assert not offenders, offenders


def test_every_stage_package_says_what_comes_in_and_goes_out():
    for init in PKG.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and re.search(r"\bIn\b.*\bOut\b", doc, re.S), f"{init.relative_to(ROOT)}: docstring needs In: ... Out: ..."


def page_modules(page: str) -> set[str]:
    """Modules the page places: ``pkg/name.py`` anywhere, and a bare ``name.py`` in a table row
    of package ``pkg/`` (a row that starts with ``| `pkg/` ``) counts as ``pkg/name.py``."""
    named = set()
    for line in page.splitlines():
        row = re.match(r"\|\s*`(\w+)/`", line)
        for name in re.findall(r"`([\w/]+\.py)`", line):
            named.add(f"{row.group(1)}/{name}" if row and "/" not in name else name)
    return named


def test_the_architecture_page_matches_the_tree():
    page = (ROOT / "docs" / "architecture.md").read_text()
    named = page_modules(page)
    modules = {p.relative_to(PKG).as_posix() for p in PKG.rglob("*.py") if p.name != "__init__.py"}
    missing = sorted(m for m in modules if m not in named)
    stale = sorted(n for n in named if n not in modules and not n.startswith(("tests/", "experiments/", "tools/")))
    assert not missing, f"modules the page does not place: {missing}"
    assert not stale, f"the page names modules that do not exist: {stale}"
