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
    assert '```sh\npython -m pip install -e ".[test]" && tscontrol compare\npython -m pytest -n auto\n```' in text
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


@pytest.mark.slow
def test_the_headline_worst_cases_reproduce():
    """The worst column of the headline, re-run on the cases that set it (seed 0, of 50; docs/harness.md).

    The whole default batch (``tscontrol compare``) takes minutes on two cores; its worst cases alone
    take seconds: case 33 sets the settle gap, 32 the band gap, 38 the gap to x_ss.
    """
    from tscontrol.compare import CompareConfig, run_batch

    readme = README.read_text()
    worst = {}
    for key, name in [("gap", "quasi-optimality gap vs the settle optimum"),
                      ("gap_band", "gap vs the STPM optimum to reach the band"),
                      ("gap_point", "gap vs the STPM optimum to x_ss itself")]:
        (row,) = table_rows(readme, name)
        worst[key] = row.strip("|").split("|")[-1].strip()
    rows = {r["index"]: r for r in run_batch(CompareConfig(only=(33, 32, 38), workers=1)).rows}
    assert all(r["status"] == "ok" for r in rows.values())
    assert f"{rows[33]['gap'] * 100:.2f} %" == worst["gap"]
    assert f"{rows[32]['gap_band'] * 100:.2f} %" == worst["gap_band"]
    assert f"{rows[38]['gap_point'] * 100:.2f} %" == worst["gap_point"]
    # each is the largest of the three cases in its own column, as in the full batch
    assert max(rows, key=lambda i: rows[i]["gap"]) == 33 and max(rows, key=lambda i: rows[i]["gap_band"]) == 32
    assert max(rows, key=lambda i: rows[i]["gap_point"]) == 38
