"""Every ```python block of README.md runs as written, and the figures its comments state hold."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks():
    text = README.read_text()
    return [(text[: m.start()].count("\n") + 1, m.group(1)) for m in re.finditer(r"```python\n(.*?)```", text, re.S)]


BLOCKS = python_blocks()


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 6


@pytest.mark.slow
@pytest.mark.parametrize("line, code", BLOCKS, ids=[f"README.md:{line}" for line, _ in BLOCKS])
def test_readme_block_runs_as_written(line, code, monkeypatch, tmp_path):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)  # anything a block writes stays out of the tree
    ns = {"__name__": f"README_md_line_{line}"}
    exec(compile(code, f"README.md:{line}", "exec"), ns)
    # figures stated in the comments of the block
    if "res.T, res.structure" in code:
        assert f"{ns['res'].T * 1e3:.4f} ms" in code and f"'{ns['res'].structure}'" in code
        assert f"N* = {ns['lim'].N} samples" in code and f"N* h = {ns['lim'].T * 1e3:.4f} ms" in code
        assert f"T = {ns['drv'].T * 1e3:.4f} ms" in code
    if "ctrl.fault_names" in code:
        c = ns["ctrl"]
        assert f"# {c.safe_state}, {c.fault}, {c.fault_names!r}, {c.latched}, {c.fault_count}".replace("'", '"') in code
