"""The documentation's code runs as written, and the figures it states hold.

Every ```python block of ``docs/*.md`` and ``docs/tutorials/*.md`` runs in a fresh namespace (in a
temporary working directory, with the Agg backend). What a ``print(...)  # comment`` line says it
prints is printed, and the results a block states in its comments (the STPM optima of
``stpm.md``, the fault state of ``safety.md``) are checked against what it computed. Relative
links and images of the pages point at files that exist, and every page is in a toctree.
"""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGES = sorted(DOCS.glob("*.md")) + sorted((DOCS / "tutorials").glob("*.md"))
TUTORIALS = [p for p in PAGES if p.parent.name == "tutorials"]


def blocks():
    out = []
    for page in PAGES:
        text = page.read_text()
        for m in re.finditer(r"```python\n(.*?)```", text, re.S):
            out.append((f"{page.relative_to(DOCS)}:{text[: m.start()].count(chr(10)) + 1}", m.group(1)))
    return out


BLOCKS = blocks()


def check_stated_figures(code, ns):
    """The figures a block states in its comments, where it states them (shared with test_readme)."""
    if "res.T, res.structure" in code:
        assert f"{ns['res'].T * 1e3:.4f} ms" in code and f"'{ns['res'].structure}'" in code
        assert f"N* = {ns['lim'].N} samples" in code and f"N* h = {ns['lim'].T * 1e3:.4f} ms" in code
        assert f"T = {ns['drv'].T * 1e3:.4f} ms" in code
    if "ctrl.fault_names" in code:
        c = ns["ctrl"]
        assert f"# {c.safe_state}, {c.fault}, {c.fault_names!r}, {c.latched}, {c.fault_count}".replace("'", '"') in code


def test_the_tutorials_have_code():
    assert len(TUTORIALS) >= 2
    assert len([b for b in BLOCKS if b[0].startswith("tutorials")]) >= len(TUTORIALS)


def test_the_moved_reference_pages_keep_their_code():
    """The blocks that moved out of the README are here (and so under test)."""
    where = {w.split(":")[0] for w, _ in BLOCKS}
    assert {"stpm.md", "sqtoc.md", "deployment.md", "commissioning.md", "safety.md"} <= where
    codes = "\n".join(c for _, c in BLOCKS)
    assert "res.T, res.structure" in codes and "ctrl.fault_names" in codes


@pytest.mark.slow
@pytest.mark.parametrize("where, code", BLOCKS, ids=[w for w, _ in BLOCKS])
def test_docs_block_runs_and_prints_what_it_states(where, code, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    ns = {"__name__": where}
    exec(compile(code, where, "exec"), ns)
    printed = capsys.readouterr().out
    stated = [line.split("#", 1)[1].strip() for line in code.splitlines()
              if line.lstrip().startswith("print(") and "#" in line.split(")", 1)[-1]]
    for s in stated:
        assert s in printed, (s, printed)
    check_stated_figures(code, ns)


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def relative_links(page):
    """(target path, anchor) of every relative Markdown link or image of a page, code blocks excluded."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    out = []
    for m in LINK.finditer(text):
        target = m.group(1)
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        out.append((path, anchor))
    return out


def slugs(page):
    """The heading anchors myst-parser makes (myst_heading_anchors = 3), as GitHub makes them."""
    out = set()
    for line in re.sub(r"```.*?```", "", page.read_text(), flags=re.S).splitlines():
        m = re.match(r"(#{1,3}) (.*)", line)
        if m:
            s = re.sub(r"[^\w\- ]", "", m.group(2).strip().lower().replace("`", ""))
            out.add(s.replace(" ", "-"))
    return out


@pytest.mark.parametrize("page", PAGES + [DOCS.parent / "README.md"], ids=lambda p: p.name)
def test_relative_links_and_images_resolve(page):
    for path, anchor in relative_links(page):
        target = (page.parent / path).resolve() if path else page
        assert target.exists(), (page.name, path)
        if anchor and target.suffix == ".md":
            assert anchor in slugs(target), (page.name, path, anchor)


def test_every_page_is_in_a_toctree():
    index = (DOCS / "index.md").read_text()
    entries = set(re.findall(r"^([\w/-]+)$", "\n".join(re.findall(r"```\{toctree\}(.*?)```", index, re.S)), re.M))
    pages = {str(p.relative_to(DOCS).with_suffix("")) for p in PAGES} - {"index"}
    assert pages <= entries, pages - entries
