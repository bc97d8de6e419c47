import contextlib
import dataclasses
import importlib.util
import io
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tscontrol import DrivePars

# headless figures: the library never selects a matplotlib backend, the tests do (matplotlib is
# imported later, by the plotting code under test)
os.environ["MPLBACKEND"] = "Agg"


@pytest.fixture(scope="session")
def pars():
    return DrivePars()


@pytest.fixture(scope="session")
def table1_c(tmp_path_factory):
    """``table1_c(out_dir, float_type=False)``: what ``generate_controller(DrivePars(), out_dir,
    float_type=float_type)`` writes, with the defaults otherwise, and its ``GeneratedCode``.

    Generated once per test process and real type into a folder nothing compiles in, then copied
    into ``out_dir`` (the generation is deterministic and its files hold no paths,
    ``tests/test_codegen_controller.py``); the returned paths point into ``out_dir``.
    """
    from tscontrol.codegen import generate_controller

    cache = {}

    def get(out_dir, float_type=False):
        key = bool(float_type)
        if key not in cache:
            cache[key] = generate_controller(DrivePars(), tmp_path_factory.mktemp("table1_c"), float_type=key)
        gen = cache[key]
        out_dir = Path(out_dir)
        shutil.copytree(gen.out_dir, out_dir, dirs_exist_ok=True)
        paths = {f.name: out_dir / getattr(gen, f.name).relative_to(gen.out_dir)
                 for f in dataclasses.fields(gen) if isinstance(getattr(gen, f.name), Path) and f.name != "out_dir"}
        return dataclasses.replace(gen, out_dir=out_dir, **paths)

    return get


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load_example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def load_example():
    """``load_example(name)`` imports ``examples/<name>.py`` as a module, for its ``main``."""
    return _load_example


def _run_main(*argv, cwd=None):
    """``tscontrol ARGV`` run by :func:`tscontrol.cli.main` in this process, as a
    :class:`subprocess.CompletedProcess` (``returncode``, ``stdout``, ``stderr``): what a
    subprocess reports, without the second or so of starting Python and importing CasADi.
    An argparse error's ``SystemExit`` gives its exit code; ``cwd`` is the working folder
    during the call.  Every CLI command keeps at least one test through a real subprocess
    (``python -m tscontrol``), which also sees what the interpreter prints at start-up."""
    from tscontrol.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return subprocess.CompletedProcess(["tscontrol", *map(str, argv)], code, out.getvalue(), err.getvalue())


@pytest.fixture
def run_main():
    """``run_main(*argv, cwd=None)``: the CLI in this process (see :func:`_run_main`)."""
    return _run_main


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_make_scheduler(config, log):
    """``-n K`` alone (xdist's default ``--dist load``) schedules by work stealing: each worker
    starts on one contiguous half of the collection and an idle worker takes tests from the end
    of a busy one's queue.  ``load`` hands out small chunks as workers free up, which splits a
    module over the workers several times: its module-scoped fixtures (a generated and
    compiled controller, a batch run) are built again for each piece.  Any other ``--dist``
    keeps its own scheduler."""
    words = [*config.invocation_params.args, *os.environ.get("PYTEST_ADDOPTS", "").split(), *config.getini("addopts")]
    explicit = any(w == "-d" or w == "--dist" or w.startswith("--dist=") for w in words)
    if config.getvalue("dist") != "load" or explicit:
        return None  # another mode, or an explicit --dist load (or -d): xdist's own scheduler
    from xdist.scheduler import WorkStealingScheduling

    return WorkStealingScheduling(config, log)
