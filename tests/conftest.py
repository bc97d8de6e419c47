import importlib.util
import os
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
