"""README.md is what a newcomer needs, its ```python blocks run as written, and its headline holds.

The README keeps the quick start, one picture, the headline table and links; everything else
lives in ``docs/`` (whose code and links ``tests/test_docs.py`` checks).
"""

import re
from pathlib import Path

import pytest

from test_docs import check_stated_figures

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def python_blocks():
    text = README.read_text()
    return [(text[: m.start()].count("\n") + 1, m.group(1)) for m in re.finditer(r"```python\n(.*?)```", text, re.S)]


BLOCKS = python_blocks()


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 1


def test_the_readme_is_short_and_has_what_a_newcomer_needs():
    text = README.read_text()
    assert len(text.splitlines()) < 200
    assert '```sh\npython -m pip install -e ".[test]" && tscontrol compare\npython -m pytest\n```' in text
    assert "`.ci/run`" in text
    assert len(re.findall(r"!\[[^\]]*\]\(docs/img/[\w.-]+\.png\)", text)) == 1
    assert "python -m pip install -r docs/requirements.txt && python -m sphinx -W --keep-going -b html docs" in text


def table_rows(text, first_cell):
    return [line for line in text.splitlines() if line.startswith(f"| {first_cell} |")]


@pytest.mark.parametrize("page", ["results.md", "harness.md"])
def test_the_headline_table_is_the_one_the_docs_state(page):
    """The README's headline rows are, figure for figure, those of the pages that explain them."""
    readme = README.read_text()
    docs = (ROOT / "docs" / page).read_text()
    names = ["quasi-optimality gap vs the settle optimum", "gap vs the STPM optimum to reach the band",
             "gap vs the STPM optimum to x_ss itself"]
    for name in names:
        row = table_rows(readme, name)
        assert len(row) == 1 and row == table_rows(docs, name), (name, page)


@pytest.mark.slow
@pytest.mark.parametrize("line, code", BLOCKS, ids=[f"README.md:{line}" for line, _ in BLOCKS])
def test_readme_block_runs_as_written(line, code, monkeypatch, tmp_path):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)  # anything a block writes stays out of the tree
    ns = {"__name__": f"README_md_line_{line}"}
    exec(compile(code, f"README.md:{line}", "exec"), ns)
    check_stated_figures(code, ns)
