"""Drives other than Table 1: references at the deployed limit (issue 16)."""

import pytest

from tscontrol import DrivePars, UnreachableReferenceError
from tscontrol.control.controller import ControllerConfig, planning_pars
from tscontrol.sim.scenarios import check_deployed_reachable, deployed_reachable_range, run_drive_step


def test_deployed_limit_is_the_clipped_planning_range_rounded_inwards():
    pars = DrivePars()
    cc = ControllerConfig()
    lo, hi = deployed_reachable_range(pars)
    a = planning_pars(pars, cc).abstract
    exact = cc.ref_margin * a.x0_hat / a.sigma
    assert hi <= exact < hi + 0.01 and lo == -hi
    assert hi == float(f"{hi:.4g}")  # the printed digits are the checked ones
    assert hi < pars.abstract.reachable_range()[1]


def test_reference_at_the_abstract_limit_refused_with_the_deployed_limit():
    pars = DrivePars()
    abstract_hi = pars.abstract.reachable_range()[1]
    _, hi = deployed_reachable_range(pars)
    with pytest.raises(UnreachableReferenceError) as exc:
        check_deployed_reachable(pars, round(abstract_hi, 3))
    assert f"{hi:.4g}" in str(exc.value)
    assert exc.value.x3_max == hi
    check_deployed_reachable(pars, hi)  # the printed limit itself is accepted


@pytest.mark.parametrize("pars", [DrivePars(), DrivePars(c=800.0)], ids=["table1", "c800"])
def test_reference_at_the_deployed_limit_is_reached_and_held(pars):
    _, hi = deployed_reachable_range(pars)
    run = run_drive_step(pars, hi, duration=0.04)
    assert run.settle_time() < 0.02
    assert abs(run.abstract_state()[-1, 3] - hi) < pars.abstract.x0_hat * 0.01
