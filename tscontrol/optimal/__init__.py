"""Reference time-optimal solutions: the STPM on Ipopt, the sampled-time limit, direct OCPs.

* :class:`AbstractSTPM`: switching-time NLP of the abstract model, exact (closed-form flows);
  targets ``"band"``, ``"point"`` and ``"settle"`` (enter the band and stay, ``docs/references.md``).
* :class:`SettleProblem`: the settle NLP (entry arcs, tail arcs in the band ending on ``x_ss``).
* :class:`SwitchingTimeProblem`: the general switching-time NLP for any CasADi arc flow.
* :func:`sampled_limit` / :class:`SampledLimit`: fewest ZOH samples N* to the target (HiGHS LP);
  :meth:`SampledLimit.settle_bracket` brackets the sampled settle limit by two LPs.
* :class:`DriveSTPM` / :func:`solve_drive_step`: the STPM on the full dq drive.
* :mod:`tscontrol.optimal.ocp`: free-final-time direct multiple-shooting OCPs (CasADi Opti).
"""

from tscontrol.optimal.result import SampledLimitResult, SettleBracketResult, STPMResult  # noqa: F401
from tscontrol.optimal.stpm import AbstractSTPM, control_pattern, state_ranges  # noqa: F401
from tscontrol.optimal.switching import SwitchingTimeProblem  # noqa: F401
from tscontrol.optimal.settle import SettleProblem  # noqa: F401
from tscontrol.optimal.sampled import SampledLimit, sampled_limit  # noqa: F401
from tscontrol.optimal.drive import DriveSTPM, drive_state, solve_drive_step  # noqa: F401
from tscontrol.optimal.ocp import DirectOCP, OCPResult, solve_direct_ocp  # noqa: F401
