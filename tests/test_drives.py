"""Drives other than Table 1: references at the deployed limit (issue 16)."""

import numpy as np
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


def test_codegen_example_reference_is_reachable():
    from tscontrol.codegen.controller import _controller_main, example_reference

    assert example_reference(DrivePars()) == -7.3  # Table 1: Fig. 4's step, unchanged
    small = DrivePars(I_max=6.0)  # torque limit 6.2 Nm: -7.3 Nm is out of reach
    _, hi = deployed_reachable_range(small)
    ref = example_reference(small)
    assert ref == pytest.approx(-0.5 * hi, rel=1e-3)
    check_deployed_reachable(small, ref)
    main_c = _controller_main(False, small, ref)
    assert "-7.3" not in main_c and f"{ref!r}"[:5] in main_c
    assert "T_s reference = %.4f Nm" in main_c  # printed by the example


def test_drive_whose_band_the_encoder_noise_fills_is_refused_naming_why():
    """A drive with little voltage for its torque (small radius r: x2 band 0.2 rad/s) chattered
    at standstill; the deployed-loop check refuses it instead of running silently."""
    from tscontrol import ParameterError
    from tscontrol.control.kalman import KalmanConfig, kalman_design
    from tscontrol.control.lqr import check_takeover_region, estimation_noise_level, lqr_design
    from tscontrol.sim.scenarios import check_deployable, run_speed_scenario

    narrow = DrivePars(p=2, psi_m=0.08, L_q=0.03, L_d=0.03, v_dc=310.0, I_max=60.0, h=100e-6)
    with pytest.raises(ParameterError, match="estimation noise fills"):
        check_deployable(narrow, ControllerConfig())  # Table 1's tuning
    with pytest.raises(ParameterError, match="estimation noise fills"):
        run_speed_scenario(narrow, duration=0.01, omega_ref=0.0, T_load=0.0, controller_config=ControllerConfig())
    # the derived tuning (the default for a drive other than Table 1) holds it at standstill
    check_deployable(narrow, speed_mode=True)
    for noise in (0.0, 0.05):
        run = run_speed_scenario(narrow, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=noise)
        late = run.t >= 0.005
        assert np.all(run["sqtoc_mode"][late] == 5) and np.abs(run.T_e[late]).max() <= 0.02 * narrow.abstract.x0_hat
    pars = DrivePars()
    cc = ControllerConfig()
    pp = planning_pars(pars, cc)
    design = lqr_design(pp, cc.sqtoc.lqr)
    P = kalman_design(pars, KalmanConfig()).P_ss
    level = check_takeover_region(pp, design, P, cc.sqtoc.lqr.leave_fraction)
    assert level == pytest.approx(estimation_noise_level(design, P, pp.abstract.sigma) / 2)
    assert level < 0.015  # Table 1: far inside
    # coarser encoders raise the level: 4x fewer lines, 4x the quantisation step
    coarse = kalman_design(pars, KalmanConfig(encoder_lines=1024)).P_ss
    assert estimation_noise_level(design, coarse, pp.abstract.sigma) > 2 * estimation_noise_level(design, P, pp.abstract.sigma)


def test_speed_pi_faster_than_half_the_resonance_is_refused_in_speed_mode():
    import dataclasses

    from tscontrol import ParameterError
    from tscontrol.control.speed import SpeedPIConfig
    from tscontrol.sim.scenarios import check_deployable, run_speed_scenario

    soft = DrivePars(c=20.0)  # resonance 14.6 Hz < 2 x 8.67 Hz
    assert soft.abstract.f_c < 2 * 8.67
    check_deployable(soft)  # torque mode: the PI is not used
    with pytest.raises(ParameterError, match="speed PI's f_n = 8.67 Hz"):
        run_speed_scenario(soft, duration=0.01, omega_ref=0.0, T_load=0.0, controller_config=ControllerConfig())
    check_deployable(soft, speed_mode=True)  # no config: the derived PI, below f_c/6
    slow = dataclasses.replace(ControllerConfig(), speed=SpeedPIConfig(f_n=soft.abstract.f_c / 6))
    check_deployable(soft, slow, speed_mode=True)
    check_deployable(DrivePars(), speed_mode=True)  # Table 1


def test_innovation_threshold_checked_against_the_encoder_step():
    import dataclasses

    from tscontrol import ParameterError
    from tscontrol.control.safety import SafetyConfig
    from tscontrol.sim.scenarios import check_deployable

    cc = dataclasses.replace(ControllerConfig(), safety=SafetyConfig(innovation_max=0.03))
    with pytest.raises(ParameterError, match="encoder steps"):
        check_deployable(DrivePars(), cc)  # 0.03 rad < 10 x 2 pi 3/4096
    check_deployable(DrivePars())
