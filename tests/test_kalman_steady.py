"""The steady-state Kalman filter (``KalmanConfig(steady_state=True)``, opt-in): the gain ``K_ss``
of the DARE and no covariance in the step.  Its update, the MX step against the flat SX form,
the closed loops of Fig. 4 and Fig. 5 and the fault scenarios against the full filter, an
unknown start angle, and the generated C."""

import math
import re

import casadi as ca
import numpy as np
import pytest

from tscontrol import DrivePars, codegen
from tscontrol.codegen.build import compiler
from tscontrol.control import controller as ctl
from tscontrol.control.kalman import KalmanConfig, kalman_design, sym_upper, wrap
from tscontrol.control.safety import FAULT_BITS
from tscontrol.errors import InputError
from tscontrol.sim.drive_loop import replay
from tscontrol.sim.scenarios import Fault, run_drive_step, run_speed_scenario

NAN = float("nan")
STEADY = ctl.ControllerConfig(kalman=KalmanConfig(steady_state=True))


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module")
def fig4_steady(pars):
    run = run_drive_step(pars, -7.3, controller_config=STEADY)
    return run, replay(pars, ctl.controller_step_function(pars, STEADY), run.X0, run.U)


def test_config_checks():
    with pytest.raises(InputError):
        KalmanConfig(steady_state=True, adapt=True)
    with pytest.raises(InputError):
        KalmanConfig(steady_state=1)
    assert KalmanConfig().steady_state is False  # the default is the full covariance filter


def test_update_is_the_steady_state_gain_and_the_memory_holds_no_covariance(pars):
    des = kalman_design(pars, STEADY.kalman)
    c = ctl.Controller(pars, STEADY)
    x0 = np.array([120.0, 0.3, 1.5, 118.0, 0.4])
    c.reset(x_hat=x0)
    theta_enc = 0.3 / pars.p + 1e-3  # 3 mrad el. from the prior
    c.step([0.5, -0.2, -0.3], theta_enc, 560.0, -7.3)
    theta = pars.p * (theta_enc + math.pi / STEADY.kalman.encoder_lines)
    innov = float(wrap(theta - x0[1]))
    want = x0 + des.K_ss * innov
    got = np.array([c.diag[k] for k in ("omega_m_hat", "theta_m_hat", "T_s_hat", "omega_l_hat", "T_l_hat")])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    assert c.diag["innovation"] == pytest.approx(innov, abs=1e-15)
    # the covariance entries hold the constant steady state (upper triangle), never propagated
    np.testing.assert_array_equal(ctl.MEM_LAYOUT.get(c.mem, "P_prior"), sym_upper(des.P_ss))


def test_mx_step_equals_the_flat_sx_reference(pars, fig4_steady):
    """Every branch (invalid samples, missed periods, the safe state, LQR and SQTOC) with the
    steady-state gain: the MX step and the flat SX form agree bit for bit."""
    _, py = fig4_steady
    rec = py["inputs"]
    rng = np.random.default_rng(5)
    n = 1200
    cols = [np.zeros((3, n)), *[np.zeros((1, n)) for _ in range(4)], np.zeros((ctl.N_MEM, n)),
            np.zeros((1, n)), np.zeros((1, n))]
    for k in range(n):
        i_abc, theta, v_dc, ref, mode, mem, tick, seq = rec[(7 * k) % len(rec)]
        mem = mem.copy()
        if k % 3 == 1:
            ctl.MEM_LAYOUT.set(mem, "x_prior", [rng.uniform(-300, 300), rng.uniform(-3, 3), rng.uniform(-8, 8),
                                                rng.uniform(-300, 300), rng.uniform(-3, 3)])
            mem[ctl.MEM_LABELS.index("lqr_prev")] = float(rng.uniform() < 0.5)
            theta = rng.uniform(0, 2 * np.pi)
        if k % 5 == 2:
            tick = (mem[ctl.MEM_LABELS.index("last_tick")] + 2 + k % 4) % 65536  # missed periods
        if k % 7 == 3:
            i_abc = np.array([NAN, 0.0, 0.0])  # an invalid sample: dead reckoning
        if k % 11 == 4:
            mem[ctl.MEM_LABELS.index("coasting")] = 1.0  # re-initialisation from the encoder
        for c, v in zip(cols, (i_abc, theta, v_dc, ref, mode, mem, tick, seq)):
            c[:, k] = np.asarray(v, float).ravel()
    f = ctl.controller_step_function(pars, STEADY)
    g = ctl.controller_reference_function(pars, STEADY)
    got, want = f.map(n)(*cols), g.map(n)(*cols)
    for a, b in zip(got, want):
        assert np.array_equal(np.array(a), np.array(b))
    diag = np.array(got[2])
    flags = np.round(diag[ctl.DIAG_LABELS.index("fault_flags")]).astype(int)
    assert np.any(flags & FAULT_BITS["missed_period"]) and np.any(flags & FAULT_BITS["current_sample"])
    assert np.any(diag[ctl.DIAG_LABELS.index("lqr_active")] > 0.5)


def test_closed_loops_equal_the_full_filters(pars, fig4_steady):
    """The scenarios start at the filter's steady state, where the full filter's covariance
    stays: with the steady-state gain Fig. 4 and Fig. 5 are the full filter's to rounding
    (same time to band and settling times)."""
    run_s, _ = fig4_steady
    run_f = run_drive_step(pars, -7.3)
    ms, mf = run_s.metrics(), run_f.metrics()
    assert ms["time_to_band"] == mf["time_to_band"]
    assert np.abs(run_s["T_s"] - run_f["T_s"]).max() < 1e-9
    assert np.abs(run_s["T_e_ref"] - run_f["T_e_ref"]).max() < 1e-8
    s5, f5 = run_speed_scenario(pars, controller_config=STEADY), run_speed_scenario(pars)
    m5s, m5f = s5.metrics(), f5.metrics()
    for k in ("startup_settling_time", "reversal_settling_time", "load_settling_time"):
        assert m5s[k] == m5f[k], k
    assert np.abs(s5["omega_l"] - f5["omega_l"]).max() < 1e-6
    assert np.array_equal(s5["sqtoc_mode"], f5["sqtoc_mode"])


@pytest.mark.parametrize("fault", [Fault("current", 0.002, 5, NAN), Fault("stale", 0.002, 60),
                                   Fault("angle", 0.002, 1, 0.2)], ids=["nan_current", "stale_60", "angle_glitch"])
def test_fault_scenarios_as_with_the_full_filter(pars, fault):
    """Where the full filter grows its covariance (coasting through a fault) the steady-state
    gain keeps K_ss: the same fault flags and safe-state periods, the band reached no later."""
    a = run_drive_step(pars, -7.3, faults=[fault], counter_start=65500)
    b = run_drive_step(pars, -7.3, faults=[fault], counter_start=65500, controller_config=STEADY)
    assert np.array_equal(a["fault_flags"], b["fault_flags"]) and np.array_equal(a["safe_state"], b["safe_state"])
    ma, mb = a.metrics(), b.metrics()
    assert mb["time_to_band"] <= ma["time_to_band"] + 1e-12
    assert mb["max_i_s_ratio"] <= 1.0 and mb["max_T_s_estimation_error"] < 2 * ma["max_T_s_estimation_error"]


def test_unknown_start_angle_is_taken_from_the_encoder(pars):
    """Without a covariance there is no 'wide' angle variance: a memory with the angle unknown
    is marked as coasted, so the first usable sample re-initialises the angle (no glitch)."""
    c = ctl.Controller(pars, STEADY)
    assert ctl.MEM_LAYOUT.get(c.mem, "coasting") == 1.0
    theta_enc = 2.0  # the rotor is far from the memory's angle 0
    c.step([0.0, 0.0, 0.0], theta_enc, 560.0, 0.0)
    th = pars.p * (theta_enc + math.pi / STEADY.kalman.encoder_lines)
    assert abs(math.remainder(c.diag["theta_m_hat"] - th, 2 * math.pi)) < 1e-9
    assert c.fault == 0 and not c.safe_state
    for _ in range(20):  # and then it tracks without glitch flags
        c.step([0.0, 0.0, 0.0], theta_enc, 560.0, 0.0)
        assert c.fault == 0
    # the full filter's memory says the same with a wide angle variance instead
    assert ctl.MEM_LAYOUT.get(ctl.initial_memory(pars), "coasting") == 0.0


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
def test_generated_c_equals_the_function(pars, fig4_steady, tmp_path):
    _, py = fig4_steady
    gen = codegen.generate_controller(pars, tmp_path, controller_config=STEADY)
    so = codegen.compile_shared(gen)
    ext = ca.external("controller_step", str(so))
    f = ctl.controller_step_function(pars, STEADY)
    worst = 0.0
    for inp in py["inputs"][::3]:
        for a, b in zip(ext(*inp), f(*inp)):
            a, b = np.array(a).ravel(), np.array(b).ravel()
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.maximum(np.abs(a), np.abs(b)), 1e-300))))
    assert worst <= 1e-12
    text = gen.source.read_text()
    body = text[text.index("/* ctl_kalman_predict_default:"):]
    body = body[:body.index("\n}\n")]
    # the prediction writes the state, no covariance (its output pointer is a work vector, so the
    # post-processing dropped the null tests: count the writes)
    assert len(re.findall(r"\bres\[0\]\[\d+\]=", body)) == 5
