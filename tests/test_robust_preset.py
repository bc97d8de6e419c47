"""The opt-in robust preset ``ControllerConfig.robust()`` (issue 8, item 3).

Pins what ``benchmarks/bench_robustness.py --preset robust`` measures on a few cases: under
inertia and stiffness mismatch the closed loop settles faster than with the defaults (the
settle time of the bench: the true state stays within the band widths around its own final
value), the current stays below 1.05 I_max, and on the nominal plant the preset reaches the
band nearly as fast as the defaults.
"""

import math

import numpy as np
import pytest

from tscontrol.cases import generate_cases
from tscontrol.control.controller import ControllerConfig, lqg_decay_rate, planning_pars
from tscontrol.control.lqr import lqr_design
from tscontrol.models import abstract_model
from tscontrol.optimal import AbstractSTPM
from tscontrol.sim.scenarios import run_drive_step
from tscontrol.targets import band_halfwidth, time_to_band

N_CASES = 4
MISMATCH = (("J_m", 0.8), ("c", 1.2), ("J_l", 0.8))


def _settle(pars, case, plant_pars, cc):
    """(settle time [s], max |i_s|/I_max, time to the band around the plant's x_ss [s])."""
    run = run_drive_step(pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, plant="drive-avg", duration=0.05,
                         plant_pars=plant_pars, x_init=case.x_init, seed=case.index, controller_config=cc)
    hw = band_halfwidth(pars)
    x_ss = np.asarray(abstract_model(plant_pars).steady_state(case.x3_ref, case.d)).ravel()
    m = run.metrics()
    return (run.settle_time(hw), max(m["max_i_s_ratio"], m.get("max_i_s_peak_ratio", 0.0)),
            time_to_band(run.t, run.abstract_state(), x_ss, hw))


@pytest.fixture(scope="module")
def cases(pars):
    return generate_cases(pars, N_CASES, 0)


@pytest.mark.parametrize("key,factor", MISMATCH)
def test_preset_settles_faster_than_the_defaults_under_mismatch(pars, cases, key, factor):
    pp = pars.scaled(**{key: factor})
    stpm = AbstractSTPM(pp)
    ratios = {"default": [], "robust": []}
    for c in cases:
        T_opt = stpm.solve(c.x_init, c.x3_ref, c.d, target="band").T
        for name, cc in (("default", None), ("robust", ControllerConfig.robust())):
            t_settle, i_max, _ = _settle(pars, c, pp, cc)
            ratios[name].append(t_settle / T_opt)
            assert i_max <= 1.05
    rob, dflt = np.array(ratios["robust"]), np.array(ratios["default"])
    # every case settles within the 50 ms run, within 9x the plant's optimum (bench worst: 8.8)
    assert np.all(np.isfinite(rob)) and rob.max() < 9.0
    # better than the defaults by a margin on the median and on the worst case (the defaults'
    # unsettled cases count as infinitely slow); not case by case: a case the defaults'
    # bang-bang part happens to finish well (J_l x0.8, case 2: 1.25 vs 4.13) stays faster
    assert np.median(rob) < 0.8 * np.median(dflt)
    assert rob.max() < 0.8 * dflt.max()


def test_preset_reaches_the_band_nominally_within_15_percent_of_the_defaults(pars, cases):
    """Nominal cost: per case the time to band of the preset is within 1.15x of the defaults'."""
    for c in cases:
        _, i_def, t_def = _settle(pars, c, pars, None)
        _, i_rob, t_rob = _settle(pars, c, pars, ControllerConfig.robust())
        assert math.isfinite(t_def) and math.isfinite(t_rob)
        assert t_rob <= 1.15 * t_def
        assert i_rob <= 1.0
    fig4 = {name: run_drive_step(pars, -7.3, duration=0.025, controller_config=cc).metrics()["time_to_band"]
            for name, cc in (("default", None), ("robust", ControllerConfig.robust()))}
    assert fig4["robust"] <= 1.15 * fig4["default"]


def test_preset_linear_worst_case_decay_rate_and_takeover_region(pars):
    """The design criterion of the preset: the linearised loop's slowest decay rate over the
    mismatched plants is at least twice the defaults'; the LQR region is still a proper
    invariant ellipsoid (stable closed loop, positive level at every holdable torque)."""
    plants = [pars] + [pars.scaled(**{k: f}) for k in ("J_m", "J_l", "c") for f in (0.8, 1.2)]

    def worst(cc):
        rates = [lqg_decay_rate(pars, cc, pp) for pp in plants]
        rates += [lqg_decay_rate(pars, cc, torque_ratio=r) for r in (1 / 0.9, 1 / 1.1)]
        return min(rates)

    cc = ControllerConfig.robust()
    assert worst(cc) > 2.0 * worst(ControllerConfig())
    assert worst(cc) > 40.0  # 1/s
    lq = lqr_design(planning_pars(pars, cc), cc.sqtoc.lqr)
    assert np.max(np.abs(np.linalg.eigvals(lq.A_cl))) < 1.0
    assert np.all(np.linalg.eigvalsh(lq.P) > 0)
    for x0_ss in (0.0, 0.5 * lq.x0_hat, -0.9 * lq.x0_hat):
        assert lq.c_value(x0_ss) > 0.0


def test_preset_is_opt_in_and_overridable():
    assert ControllerConfig() != ControllerConfig.robust()
    assert ControllerConfig().kalman.sigma_Ts_rate == 0.0
    assert ControllerConfig.robust(current_filter_gain=1.0).current_filter_gain == 1.0
    assert ControllerConfig.robust(current_filter_gain=1.0).kalman == ControllerConfig.robust().kalman
