"""Exception types of the toolbox.

Every error the public API raises on purpose derives from :class:`TscontrolError`,
so callers can catch one type; the CLI turns any of them into exit code 2 and a
single line on stderr.
"""


class TscontrolError(Exception):
    """Base class of every documented tscontrol error."""


class InputError(TscontrolError, ValueError):
    """An argument is malformed, non-finite or out of range."""


class ParameterError(InputError):
    """A drive parameter is missing, unknown, non-finite or physically impossible.

    Attributes
    ----------
    key : str or None
        The offending parameter name.
    value : object
        The offending value.
    """

    def __init__(self, message, key=None, value=None):
        super().__init__(message)
        self.key = key
        self.value = value


class UnreachableReferenceError(InputError):
    """A torsional-torque reference cannot be held in steady state.

    The steady state eq. (14) needs ``|sigma*x3_ref - (sigma-1)*d| <= x0_hat``.

    Attributes
    ----------
    x3_ref, d : float
        The requested reference and load torque [Nm].
    x3_min, x3_max : float
        The reachable interval of references for this load [Nm].
    """

    def __init__(self, x3_ref, d, x3_min, x3_max, name="x3_ref"):
        what = "reference" if name == "x3_ref" else "torsional torque"
        super().__init__(
            f"unreachable {what} {name}={x3_ref:g} Nm with load d={d:g} Nm: "
            f"the reachable references are [{x3_min:.4g}, {x3_max:.4g}] Nm "
            f"(largest magnitude {max(abs(x3_min), abs(x3_max)):.4g} Nm)"
        )
        self.x3_ref = x3_ref
        self.d = d
        self.x3_min = x3_min
        self.x3_max = x3_max


class SolverError(TscontrolError, RuntimeError):
    """A numerical solver did not deliver a verified solution.

    Attributes
    ----------
    status : str
        The solver's own return status (for Ipopt, e.g. ``'Infeasible_Problem_Detected'``).
    residual : float
        The best terminal/constraint residual that was reached (inf if none).
    """

    def __init__(self, message, status="unknown", residual=float("inf")):
        super().__init__(f"{message} (status={status}, best residual={residual:.3g})")
        self.status = status
        self.residual = residual


class InfeasibleTargetError(InputError):
    """The target cannot be reached from the given initial state.

    For the abstract model, ``x1 - k1 (x0 - sigma x3)`` is invariant (eq. (11)): an
    initial state off that manifold can never reach ``x_ss`` exactly, and reaches the
    band only if it is off by less than the band allows.  Also raised for an initial
    state that already violates a hard constraint (``|x0| > x0_hat``).
    """


class BatchInUseError(InputError):
    """A batch output folder is locked by another running ``compare`` (one writer per folder).

    Attributes
    ----------
    folder : str
        The output folder.
    pid : int or None
        The process that holds the lock, as recorded in the lock file.
    """

    def __init__(self, message, folder=None, pid=None):
        super().__init__(message)
        self.folder = folder
        self.pid = pid
