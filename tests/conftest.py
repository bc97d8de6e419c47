import numpy as np
import pytest

from tscontrol import DrivePars


@pytest.fixture(scope="session")
def pars():
    return DrivePars()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
