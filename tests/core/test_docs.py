"""The README stays short and every page it and the docs link to exists: a moved or renamed page,
or an image that is gone, fails here."""
import re

from conftest import ROOT

README = ROOT / "README.md"
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_the_readme_is_short_and_starts_with_the_two_commands():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300, "the README is over 300 lines: move the detail into docs/"
    blocks = re.findall(r"```bash\n(.*?)\n```", text, re.S)
    assert "python -m smashg_torch.demo" in blocks[0] and "python -m pytest" in blocks[1]


def test_every_local_link_of_the_readme_and_the_docs_resolves():
    broken = []
    for page in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        for target in LINK.findall(page.read_text(encoding="utf-8")):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_every_docs_page_is_linked_from_the_readme():
    text = README.read_text(encoding="utf-8")
    pages = {p.name for p in (ROOT / "docs").glob("*.md")}
    missing = [name for name in sorted(pages) if f"docs/{name}" not in text]
    assert not missing, f"docs pages the README does not link: {missing}"
