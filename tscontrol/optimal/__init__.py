"""Reference time-optimal solutions: the STPM on Ipopt, the sampled-time limit, direct OCPs.

* :class:`AbstractSTPM`: switching-time NLP of the abstract model, exact (closed-form flows).
* :class:`SwitchingTimeProblem`: the general switching-time NLP for any CasADi arc flow.
* :func:`sampled_limit` / :class:`SampledLimit`: fewest ZOH samples N* to the target (HiGHS LP).
* :class:`DriveSTPM` / :func:`solve_drive_step`: the STPM on the full dq drive.
* :mod:`tscontrol.optimal.ocp`: free-final-time direct multiple-shooting OCPs (CasADi Opti).
"""

from tscontrol.optimal.result import SampledLimitResult, STPMResult  # noqa: F401
from tscontrol.optimal.stpm import AbstractSTPM, control_pattern, state_ranges  # noqa: F401
from tscontrol.optimal.switching import SwitchingTimeProblem  # noqa: F401
from tscontrol.optimal.sampled import SampledLimit, sampled_limit  # noqa: F401
from tscontrol.optimal.drive import DriveSTPM, drive_state, solve_drive_step  # noqa: F401
from tscontrol.optimal.ocp import DirectOCP, OCPResult, solve_direct_ocp  # noqa: F401
