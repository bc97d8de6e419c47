"""The tutorials' code runs as written, and what a ``print(...)  # comment`` line says it prints is printed."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGES = sorted((DOCS / "tutorials").glob("*.md"))


def blocks():
    out = []
    for page in PAGES:
        text = page.read_text()
        for m in re.finditer(r"```python\n(.*?)```", text, re.S):
            out.append((f"{page.relative_to(DOCS)}:{text[: m.start()].count(chr(10)) + 1}", m.group(1)))
    return out


BLOCKS = blocks()


def test_the_tutorials_have_code():
    assert len(PAGES) >= 2 and len(BLOCKS) >= len(PAGES)


@pytest.mark.slow
@pytest.mark.parametrize("where, code", BLOCKS, ids=[w for w, _ in BLOCKS])
def test_tutorial_block_runs_and_prints_what_it_states(where, code, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, where, "exec"), {"__name__": where})
    printed = capsys.readouterr().out
    stated = [line.split("#", 1)[1].strip() for line in code.splitlines()
              if line.lstrip().startswith("print(") and "#" in line.split(")", 1)[-1]]
    for s in stated:
        assert s in printed, (s, printed)
