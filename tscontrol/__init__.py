"""tscontrol: time-optimal control of the torsional torque in a two-mass system.

Implements and extends Fuentes, Kalise, Kennel, *Smoothened Quasi-Time-Optimal
Control for the Torsional Torque in a Two-Mass-System* (RICAM-Report 2015-01).
"""

import os as _os

# The toolbox's NLPs, LPs and matrices are tiny: CasADi's bundled OpenBLAS (loaded lazily
# with Ipopt/MUMPS) spends more on its thread pool than on the work; one thread made the
# STPM 7-9x faster on the 2-core reference machine (see README, "Threads").  A value the
# user has set is kept.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"

from tscontrol.errors import (  # noqa: F401
    ParameterError,
    SolverError,
    TscontrolError,
    UnreachableReferenceError,
    InputError,
)
from tscontrol.params import AbstractPars, DrivePars  # noqa: F401
