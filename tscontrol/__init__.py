"""tscontrol: time-optimal control of the torsional torque in a two-mass system.

Implements and extends Fuentes, Kalise, Kennel, *Smoothened Quasi-Time-Optimal
Control for the Torsional Torque in a Two-Mass-System* (RICAM-Report 2015-01).
"""

__version__ = "0.1.0"

from tscontrol.errors import (  # noqa: F401
    ParameterError,
    SolverError,
    TscontrolError,
    UnreachableReferenceError,
    InputError,
)
from tscontrol.params import AbstractPars, DrivePars  # noqa: F401
