"""The settle-aware SQTOC preset (beyond the paper): the swing-entry Gamma and the swing capture.

Checked against independent references: the exact ZOH of the abstract model (scipy's matrix
exponential inside ``abstract_model``) for the Gamma curve and the closed loop, and an exact
LP on the sampled model (HiGHS) for the fewest samples after which *any* admissible input can
enter the band and stay (a lower bound for every sampled loop that settles).
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
import scipy.optimize as so
import scipy.sparse as sp
from scipy.linalg import expm

from tscontrol.cases import small_step_cases, step_case
from tscontrol.control.kalman import KalmanConfig, kalman_design
from tscontrol.control.sqtoc import (
    MODES, SQTOCConfig, estimate_std, settle_margin, sqtoc_function, sqtoc_numeric, sqtoc_preset,
)
from tscontrol.errors import InputError, ParameterError
from tscontrol.models import abstract_model
from tscontrol.models.gamma import gamma_expressions, settle_gamma_expressions
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.targets import band_halfwidth, in_band


def _gamma_fn(ap, x3_ref, d, delta):
    x2 = ca.SX.sym("x2")
    return ca.Function("g", [x2], list(settle_gamma_expressions(ap, x2, x3_ref, d, delta)))


def test_swing_gamma_with_zero_delta_is_the_paper_gamma(pars):
    ap = pars.abstract
    x2 = ca.SX.sym("x2")
    g0 = ca.Function("g0", [x2], list(gamma_expressions(ap, x2, -7.3, 1.0)))
    g1 = _gamma_fn(ap, -7.3, 1.0, 0.0)
    for v in np.linspace(-300, 300, 61):
        a = np.array([float(q) for q in g0(v)])
        b = np.array([float(q) for q in g1(v)])
        assert np.allclose(a[:3], b[:3], rtol=0, atol=1e-9), v


@pytest.mark.parametrize("branch", [1.0, -1.0])
def test_swing_gamma_is_the_backward_trajectory_from_the_swing_entry(pars, branch):
    """Backwards from x_T with u = s u_hat until x0 = -s x0_hat, then u = 0 (exact flow)."""
    ap = pars.abstract
    am = abstract_model(pars)
    x3_ref, d = -9.61, -2.39
    delta = 0.9 * band_halfwidth(pars)[0]
    g = _gamma_fn(ap, x3_ref, d, delta)
    x_ss = np.asarray(am.steady_state(x3_ref, d)).ravel()
    x_T = x_ss + delta * np.array([-branch, 0.0, branch * ap.k1, -branch / ap.sigma])
    A, B, E = am.A, am.B, am.E

    def back(x, t, u):  # exact backward flow of eq. (11) over t with constant u
        M = np.zeros((6, 6))
        M[:4, :4] = -A
        M[:4, 4] = -(B * u + E * d)
        return (expm(M * t) @ np.concatenate([x, [1.0, 0.0]]))[:4]

    t_ramp = ap.tau0 * (ap.x0_hat + branch * x_T[0]) / ap.u_hat
    worst = 0.0
    for t in np.linspace(1e-5, t_ramp, 25):  # the final arc
        x = back(x_T, t, branch * ap.u_hat)
        gx = np.array([float(q) for q in g(x[2])])
        worst = max(worst, abs(gx[2] - x[3]), abs(gx[0] - x[0]) / ap.x0_hat)
    x_b = back(x_T, t_ramp, branch * ap.u_hat)
    assert x_b[0] == pytest.approx(-branch * ap.x0_hat, abs=1e-9)
    for t in np.linspace(1e-5, 1.5e-3, 15):  # the hold arc at the torque limit
        x = back(x_b, t, 0.0)
        gx = np.array([float(q) for q in g(x[2])])
        worst = max(worst, abs(gx[2] - x[3]))
    assert worst < 1e-9
    # t_go of the final arc is the time from the point to x_T
    x = back(x_T, 0.5 * t_ramp, branch * ap.u_hat)
    assert float(g(x[2])[3]) == pytest.approx(0.5 * t_ramp, rel=1e-9)


#: The first settle preset (the swing that peaks exactly at x3_ref, within 3 periods of slew), as
#: it was: without the final arc's split and side (``final_arc``), which came later.
FIRST_SETTLE = SQTOCConfig.settle(settle_share=0.9, corner_capture=False, capture_slew_periods=3.0,
                                  lqr_in_capture=False, final_arc=0.0)
#: The band-corner capture alone: the LQR only at the top of the last swing.
CAPTURE = SQTOCConfig.settle(lqr_in_capture=False)


def test_presets_and_validation():
    """The default is the settle-aware SQTOC (capture, LQR inside it, back-EMF-aware, the
    filter's margin filled in by the controller); paper and equilibrium have no capture."""
    assert SQTOCConfig.paper() == SQTOCConfig(back_emf=False, band_aim=0.0, settle_share=0.0, corner_capture=False,
                                              capture_slew_periods=3.0, lqr_in_capture=False, lqr_band_entry=False,
                                              saturation_aware=False, capture_speed_band=False,
                                              capture_holds_top=False, capture_late=False, final_arc=0.0)
    cfg = SQTOCConfig()
    assert cfg == SQTOCConfig.settle() == sqtoc_preset("settle")
    assert cfg.settle_share == 0.95 and cfg.band_aim == 0.0 and cfg.corner_capture and cfg.lqr_in_capture
    assert cfg.back_emf and cfg.estimate_std is None and cfg.lqr_band_entry and cfg.saturation_aware
    assert cfg.capture_speed_band and cfg.capture_holds_top and cfg.capture_late and cfg.capture_hold == 0.0
    assert cfg.final_arc == 0.05  # the final arc's side within 5 % of the settle band of Gamma (docs/sqtoc.md)
    assert cfg.capture_slew_periods >= 26  # more than a ramp across +-x0_hat: no ramp limit
    eq = SQTOCConfig.equilibrium()
    assert eq == sqtoc_preset("equilibrium") and eq == dataclasses.replace(SQTOCConfig.paper(), band_aim=0.05)
    assert SQTOCConfig.paper() == sqtoc_preset("paper")
    with pytest.raises(InputError, match="settle, equilibrium, paper"):
        sqtoc_preset("default")
    for bad in ({"settle_share": 1.0}, {"settle_share": -0.1}, {"capture_share": 0.0},
                {"capture_periods": -1.0}, {"capture_slew_periods": 0.0}, {"band_aim": float("nan")},
                {"final_arc": -0.01}, {"final_arc": 1.0},
                {"settle_share": 0.0}):  # the corner capture needs settle_share > 0
        with pytest.raises(InputError):
            SQTOCConfig(**bad)


def _x_init(pars, x0, x2, x3):
    a = pars.abstract
    return np.array([x0, a.k1 * (x0 - a.sigma * x3), x2, x3])


def test_capture_region_is_invariant_on_its_boundary(pars, rng):
    """States on the boundary of the capture region (swing amplitude = capture_share of the x3
    band, moving towards x3_ref, x0 on the swing's torque): those in the band never leave it in
    the closed loop; those just outside enter it within ``capture_periods`` and stay; all are
    handed to the LQR, which keeps them in the band."""
    ap = pars.abstract
    cfg = FIRST_SETTLE
    hw = band_halfwidth(pars)
    am = abstract_model(pars)
    A = cfg.capture_share * hw[3] * (1 - 1e-9)
    phi_edge = math.asin(1.0 - hw[3] / A)  # the swing angle at the band edge
    for i in range(16):
        d = rng.uniform(-3.0, 3.0)
        x3_ref = rng.uniform(-6.0, 6.0)
        s_m = rng.choice([-1.0, 1.0])
        # in the band (i even) or up to capture_periods before the band edge (i odd)
        lo = phi_edge if i % 2 == 0 else phi_edge - 0.9 * ap.omega_c * cfg.capture_periods * ap.h
        phi = rng.uniform(lo, phi_edge if i % 2 else 0.45 * math.pi)
        x3_c = x3_ref - s_m * A
        x3 = x3_c + s_m * A * math.sin(phi)
        x2 = s_m * A * math.cos(phi) * ap.k1 * ap.sigma
        x_ss = np.asarray(am.steady_state(x3_ref, d)).ravel()
        x0 = x_ss[0] - ap.sigma * s_m * A
        x = _x_init(pars, x0, x2, x3)
        assert in_band(x, x_ss, hw)[0] == (i % 2 == 0)
        o = sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg)
        assert o["mode"] == MODES["capture"]
        run = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=cfg)
        assert run.time_to_band() <= cfg.capture_periods * ap.h + 1e-12, (d, x3_ref, phi)
        assert not run.leaves_band_after_entry()
        assert run.lqr_active[-1] == 1.0
        assert set(np.unique(run.mode)) <= {MODES["capture"], MODES["lqr"]}


def _settle_lower_bound(pars, case, K=120):
    """Fewest samples N such that an admissible ZOH input is in the band at samples N..N+K
    (exact LP, HiGHS): no sampled loop that settles can enter the band for good earlier."""
    a = pars.abstract
    am = abstract_model(pars)
    Ad, Bd, Ed = am.Ad, am.Bd, am.Ed
    x_ss = np.asarray(am.steady_state(case.x3_ref, case.d)).ravel()
    hw = band_halfwidth(pars)

    def feasible(N):
        T = N + K
        Sx = sp.kron(sp.identity(T), sp.identity(4)) - sp.kron(sp.eye(T, k=-1), sp.csr_matrix(Ad))
        Su = -sp.kron(sp.identity(T), sp.csr_matrix(Bd.reshape(4, 1)))
        Aeq = sp.hstack([Su, Sx]).tocsr()
        beq = np.tile(Ed * case.d, T)
        beq[:4] += Ad @ np.asarray(case.x_init, float)
        lb = np.full(5 * T, -np.inf)
        ub = np.full(5 * T, np.inf)
        lb[:T], ub[:T] = -a.u_hat, a.u_hat
        XL, XU = lb[T:].reshape(T, 4), ub[T:].reshape(T, 4)
        XL[:, 0], XU[:, 0] = -a.x0_hat, a.x0_hat
        XL[N - 1:] = np.maximum(XL[N - 1:], x_ss - hw)
        XU[N - 1:] = np.minimum(XU[N - 1:], x_ss + hw)
        lb[T:], ub[T:] = XL.ravel(), XU.ravel()
        r = so.linprog(np.zeros(5 * T), A_eq=Aeq, b_eq=beq, bounds=np.column_stack([lb, ub]), method="highs")
        assert r.status in (0, 2)
        return r.status == 0

    lo, hi = 1, 200
    assert feasible(hi) and not feasible(lo)
    while hi - lo > 1:
        m = (lo + hi) // 2
        lo, hi = (lo, m) if feasible(m) else (m, hi)
    return hi * a.h


def test_small_step_settles_much_sooner_and_never_below_the_admissible_bound(pars):
    """The issue's -9.95 -> -9.61 Nm step with -2.39 Nm load: the paper-like default steers to
    the equilibrium (2.07 ms); the first settle preset enters the band on the swing (measured
    1.290 ms), above the lower bound of any admissible sampled loop (the LP)."""
    case = step_case(pars, -9.61, -9.95, -2.39)
    t_def = simulate_abstract(pars, case, duration=0.06, config=SQTOCConfig.equilibrium()).time_to_band()
    run = simulate_abstract(pars, case, duration=0.06, config=FIRST_SETTLE)
    t_new = run.time_to_band()
    t_low = _settle_lower_bound(pars, case)
    assert t_low - 1e-12 <= t_new <= 0.65 * t_def
    assert MODES["capture"] in set(run.mode.tolist())
    assert run.max_abs_x0() <= pars.abstract.x0_hat + 1e-9
    assert not run.leaves_band_after_entry()


def test_paper_and_equilibrium_never_capture(pars):
    """The presets without the capture (settle_share = 0) never enter the capture mode, the
    default does on the Fig. 4 step, and all keep the Function's outputs (the C wrapper and the
    simulators read them by position)."""
    for cfg in (SQTOCConfig.paper(), SQTOCConfig.equilibrium()):
        run = simulate_abstract(pars, step_case(pars, -7.3, 0.0), duration=0.03, config=cfg)
        assert MODES["capture"] not in set(run.mode.tolist())
        assert sqtoc_function(pars, cfg).n_out() == sqtoc_function(pars).n_out()
    assert MODES["capture"] in set(simulate_abstract(pars, step_case(pars, -7.3, 0.0), duration=0.03).mode.tolist())


# ---------------------------------------------------------------- the band-corner capture

def _on_brake_swing(pars, cfg, x3_ref, d, m, psi, peak_share=1.0):
    """The state on the braked swing (centre x3_ref - m W, x0 on its torque) whose peak is
    ``peak_share`` W beyond x3_ref, at the swing angle psi (moving in direction m)."""
    ap = pars.abstract
    W = settle_margin(pars, cfg)[1] * band_halfwidth(pars)[3]
    x_ss = np.asarray(abstract_model(pars).steady_state(x3_ref, d)).ravel()
    R = W * (1.0 + peak_share)
    x3 = x3_ref - m * W + m * R * math.sin(psi)
    x2 = m * R * math.cos(psi) * ap.k1 * ap.sigma
    return _x_init(pars, x_ss[0] - ap.sigma * m * W, x2, x3), x_ss


@pytest.mark.parametrize("with_estimate", [False, True])
def test_corner_capture_region_is_invariant_on_its_boundary(pars, rng, with_estimate):
    """The band-corner capture's region on its boundary (issue item 5): states whose braked
    swing peaks exactly at the largest allowed excursion W beyond x3_ref, anywhere on its
    in-band rise, and states on the switch A = W to the swing that peaks at x3_ref.  Each is
    captured, never leaves the band in the closed loop, keeps |x0| <= x0_hat, and ends in the
    LQR at the steady state.  With the Kalman filter's margin (``with_estimate``) W is the
    pulled-in share of :func:`settle_margin`."""
    ap = pars.abstract
    cfg = CAPTURE.with_estimate(pars) if with_estimate else CAPTURE
    hw = band_halfwidth(pars)
    W = settle_margin(pars, cfg)[1] * hw[3]
    for i in range(24):
        d = rng.uniform(-3.0, 3.0)
        x3_ref = rng.uniform(-6.0, 6.0)
        m = rng.choice([-1.0, 1.0])
        if i % 3 < 2:  # braked swing with the peak on the boundary, in the band, before its peak
            psi_in = math.asin((W - hw[3]) / (2 * W))
            psi = rng.uniform(psi_in, 0.49 * math.pi) if i % 3 == 0 else psi_in + 1e-9
            x, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, 1.0 - 1e-9)
        else:  # on the switch A = W: the swing about x3_ref - m W that peaks at x3_ref
            psi = rng.uniform(math.asin(1 - hw[3] / W), 0.49 * math.pi)
            x, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, 0.0)
        assert in_band(x, x_ss, hw)[0]
        o = sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg)
        assert o["mode"] == MODES["capture"], (i, d, x3_ref, m, psi)
        if i % 3 < 2:  # just outside the region (the swing would peak beyond W): not captured
            x_out, _ = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, 1.0 + 1e-6)
            assert sqtoc_numeric(pars, x_out, d, x3_ref, 0.0, 0.0, cfg)["mode"] != MODES["capture"]
        run = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=cfg)
        assert run.time_to_band() == 0.0 and not run.leaves_band_after_entry(), (i, d, x3_ref, m, psi)
        assert set(np.unique(run.mode)) <= {MODES["capture"], MODES["lqr"]}
        assert run.lqr_active[-1] == 1.0
        assert run.max_abs_x0() <= ap.x0_hat + 1e-9
        assert np.all(np.abs(run.x[-1] - x_ss)[[0, 2, 3]] <= 0.05 * hw[[0, 2, 3]])


def test_corner_capture_with_a_torque_margin_holds_its_torque_inside_it_and_stays_invariant(pars, rng):
    """With the torque's margin (``current_std``) the swing centre's offset is at most
    ``Wo = capture_torque_offset(x0_ss)`` < W and a brake's peak at most ``min(W, 2 Wo)``: states
    on that boundary (and on the switch A = Wo) are captured, the state just beyond is not, the
    closed loop never leaves the band, and the torque stays within ``sigma Wo`` of ``x0_ss``."""
    from tscontrol.control.sqtoc import capture_torque_offset, torque_gradient_table

    ap = pars.abstract
    hw = band_halfwidth(pars)
    g0 = torque_gradient_table(pars)[1][0]
    for share in (0.7, 0.4):  # Wo about share W: the peak bound W, then 2 Wo
        W = CAPTURE.capture_share * hw[3]
        std = (CAPTURE.capture_share - share * CAPTURE.capture_share * ap.sigma * hw[3] / hw[0]) * hw[0] / 3.0 / g0
        cfg = dataclasses.replace(CAPTURE, current_std=std)
        for i in range(12):
            d = rng.uniform(-3.0, 3.0)
            x3_ref = rng.uniform(-6.0, 6.0)
            m = rng.choice([-1.0, 1.0])
            x_ss = np.asarray(abstract_model(pars).steady_state(x3_ref, d)).ravel()
            Wo = capture_torque_offset(pars, cfg, float(x_ss[0]))
            assert Wo == pytest.approx(share * W, rel=0.06) and Wo < W
            P = min(W, 2.0 * Wo)

            def on_swing(peak, psi):  # centre x3_ref - m Wo, radius Wo + peak, x0 on its torque
                R = Wo + peak
                x3 = x3_ref - m * Wo + m * R * math.sin(psi)
                return _x_init(pars, x_ss[0] - ap.sigma * m * Wo, m * R * math.cos(psi) * ap.k1 * ap.sigma, x3)

            psi_in = math.asin(max(-1.0, (Wo - hw[3]) / (Wo + P)))
            if i % 2 == 0:  # a brake whose peak is on the boundary, in the band, before its peak
                psi = rng.uniform(psi_in, 0.49 * math.pi)
                x = on_swing(P * (1 - 1e-9), psi)
                assert sqtoc_numeric(pars, on_swing(P * (1 + 1e-6), psi), d, x3_ref, 0.0, 0.0, cfg)["mode"] \
                    != MODES["capture"]
            else:  # on the switch A = Wo: the swing about x3_ref - m Wo that peaks at x3_ref
                psi = rng.uniform(math.asin(max(-1.0, 1 - hw[3] / Wo)), 0.49 * math.pi)
                x = on_swing(0.0, psi)
            assert in_band(x, x_ss, hw)[0]
            assert sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg)["mode"] == MODES["capture"], (share, i)
            run = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=cfg)
            assert run.time_to_band() == 0.0 and not run.leaves_band_after_entry(), (share, i)
            held = np.asarray(run.mode) == MODES["capture"]
            assert held.sum() > 10  # the state after each held period: on the held torque
            assert np.all(np.abs(run.x[1:, 0][held] - x_ss[0]) <= ap.sigma * Wo * (1 + 1e-9) + 1e-12)
            assert run.lqr_active[-1] == 1.0


def test_corner_capture_predicts_the_swing_after_the_torque_ramp(pars, rng):
    """States outside the band that a torque ramp of up to 20 periods brings exactly onto the
    boundary swing (peak W beyond x3_ref) at the band edge, built by running the exact flow
    backwards along the ramp: the capture takes them at once (its prediction of the ramp's end
    is exact), they enter the band within the ramp plus capture_periods plus one period, and
    stay."""
    ap = pars.abstract
    am = abstract_model(pars)
    cfg = SQTOCConfig.settle()
    hw = band_halfwidth(pars)
    W = cfg.capture_share * hw[3]
    slew = ap.u_hat * ap.h / ap.tau0
    n_ok = 0
    for i in range(16):
        d = rng.uniform(-2.0, 2.0)
        x3_ref = rng.uniform(-5.0, 5.0)
        m = rng.choice([-1.0, 1.0])
        psi_in = math.asin((W - hw[3]) / (2 * W))
        psi = psi_in - rng.uniform(0.0, 0.9) * ap.omega_c * cfg.capture_periods * ap.h
        x_end, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, 1.0 - 1e-6)
        n_r = rng.uniform(1.0, 20.0)
        if abs(x_end[0] - m * n_r * slew) > ap.x0_hat:
            continue
        t_r = n_r * ap.h
        M = np.zeros((6, 6))  # exact backward flow along the ramp u = m u_hat
        M[:4, :4] = -am.A
        M[:4, 4] = -(am.B * m * ap.u_hat + am.E * d)
        x = (expm(M * t_r) @ np.concatenate([x_end, [1.0, 0.0]]))[:4]
        assert x[0] == pytest.approx(x_end[0] - m * n_r * slew, abs=1e-9)
        assert not in_band(x, x_ss, hw)[0]
        o = sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg)
        assert o["mode"] == MODES["capture"], (i, d, x3_ref, m, n_r)
        assert o["T_e_ref"] == pytest.approx(x_end[0], abs=1e-9)  # the swing's torque: the ramp's end
        run = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=cfg)
        assert run.time_to_band() <= t_r + (cfg.capture_periods + 1) * ap.h + 1e-12, (i, d, x3_ref, m, n_r)
        assert not run.leaves_band_after_entry()
        assert run.max_abs_x0() <= ap.x0_hat + 1e-9
        n_ok += 1
    assert n_ok >= 10


#: (x3_from, x3_ref, d) [Nm]: the issue's four rows and two of the benchmark's small steps
#: (``benchmarks/bench_sqtoc_gap.py``, seed 1) where the first settle preset was 10-64 % late.
NAMED_STEPS = [
    (0.0, -7.3, 0.0),
    (-9.95, -9.61, -2.39),
    (-8.875, -8.109, 2.45),
    (0.116, -0.490, -2.84),
    (0.8278705130725879, 1.0774769169101108, -0.5448051817850326),
    (0.8630027968700009, 0.3947163548027183, 1.612630559454999),
]


@pytest.mark.parametrize("x3_from, x3_ref, d", NAMED_STEPS)
def test_corner_capture_settles_within_a_sample_of_the_admissible_optimum(pars, x3_from, x3_ref, d):
    """Against the admissible sampled settle optimum (upper LP of the bracket, M = 120,
    HiGHS): the preset settles at most one period after it (measured: on or before it on the
    four issue rows, one period after on the two small steps) and never before the lower bound
    of any sampled loop that settles; the first settle preset was later by more than a period
    on all but the first of these."""
    from tscontrol.optimal import sampled_limit

    ap = pars.abstract
    case = step_case(pars, x3_ref, x3_from, d)
    b = sampled_limit(pars, case.x_init, case.x3_ref, case.d, target="settle", M=120)
    run = simulate_abstract(pars, case, duration=0.06, config=SQTOCConfig.settle())
    t_new = run.time_to_band()
    assert b.N_lower * ap.h - 1e-12 <= t_new <= b.T + ap.h + 1e-12
    assert not run.leaves_band_after_entry()
    assert run.max_abs_x0() <= ap.x0_hat + 1e-9
    t_old = simulate_abstract(pars, case, duration=0.06, config=FIRST_SETTLE).time_to_band()
    if x3_from != 0.0:
        assert t_old > b.T + 1.5 * ap.h


# ---------------------------------------------------------------- the estimate's margin

def test_estimate_std_comes_from_the_filters_steady_state_covariance(pars):
    """The margin's standard deviation: the root sum of squares of the T_s, the shaft-speed
    (over k1 sigma) and the centre's (sigma - 1)/sigma T_l errors of the DARE prior covariance;
    it grows with the filter's torque-input noise and is at least the T_s error alone."""
    ap = pars.abstract
    P = kalman_design(pars, KalmanConfig()).P_ss
    s = estimate_std(pars)
    assert s == pytest.approx(0.0312, abs=5e-4)  # docs/sqtoc.md
    assert s > math.sqrt(P[2, 2])
    e_q = np.array([1.0, 0, 0, -1.0, 0]) / (ap.k1 * ap.sigma)
    assert s**2 == pytest.approx(P[2, 2] + e_q @ P @ e_q + ((ap.sigma - 1) / ap.sigma) ** 2 * P[4, 4], rel=1e-12)
    assert estimate_std(pars, KalmanConfig(sigma_Te=0.1)) > s


def test_margin_pulls_both_shares_in_and_is_nothing_without_estimation_noise(pars, rng):
    """``estimate_std = 0`` (the abstract plant) keeps the preset's shares; otherwise both lose
    ``k std / w3``, and the function is exactly the one with those shares and no margin."""
    hw3 = band_halfwidth(pars)[3]
    base = SQTOCConfig.settle()
    assert settle_margin(pars, base) == (base.settle_share, base.capture_share)  # None: an exact state
    assert settle_margin(pars, SQTOCConfig(estimate_std=0.0)) == (base.settle_share, base.capture_share)
    eq = SQTOCConfig.equilibrium()
    assert eq.with_estimate(pars) == eq  # not settle-aware: unchanged
    given = SQTOCConfig(estimate_std=0.02)
    assert given.with_estimate(pars) == given  # an explicit value is kept
    cfg = base.with_estimate(pars)
    assert cfg.estimate_std == estimate_std(pars) and cfg.margin_sigmas == 3.0
    ss, cs = settle_margin(pars, cfg)
    m = cfg.margin_sigmas * cfg.estimate_std / hw3
    assert ss == pytest.approx(0.95 - m, rel=1e-12) and cs == pytest.approx(0.95 - m, rel=1e-12)
    same = SQTOCConfig.settle(settle_share=ss, capture_share=cs)
    f, g = sqtoc_function(pars, cfg), sqtoc_function(pars, same)
    hw = band_halfwidth(pars)
    x_ss = np.asarray(abstract_model(pars).steady_state(-2.0, 0.7)).ravel()
    for _ in range(40):
        x = _x_init(pars, x_ss[0] + rng.uniform(-3, 3) * hw[0], rng.uniform(-2, 2) * hw[2],
                    x_ss[3] + rng.uniform(-3, 3) * hw[3])
        a, b = f(x, 0.7, -2.0, 0.0, 0.0, 0.0), g(x, 0.7, -2.0, 0.0, 0.0, 0.0)  # no capture under way
        assert float(a[0]) == float(b[0]) and float(a[1]) == float(b[1])


def test_margin_that_fills_the_band_is_refused(pars):
    for bad in ({"estimate_std": -0.01}, {"margin_sigmas": -1.0}, {"estimate_std": math.inf}):
        with pytest.raises(InputError):
            SQTOCConfig.settle(**bad)
    with pytest.raises(ParameterError, match="margin"):
        sqtoc_function(pars, SQTOCConfig.settle(estimate_std=0.1))  # 3 x 0.1 Nm > the 0.226 Nm band


def test_lqr_may_take_over_inside_the_capture_and_the_region_stays_invariant(pars, rng):
    """``lqr_in_capture``: the LQR takes over inside its (invariant) region while the capture
    applies.  From the capture region's boundary (with the filter's margin) the closed loop
    still never leaves the band, keeps |x0| <= x0_hat and ends in the LQR at x_ss, and the
    LQR is active sooner than without the option."""
    ap = pars.abstract
    assert SQTOCConfig().lqr_in_capture
    cfg = SQTOCConfig.settle().with_estimate(pars)
    plain = CAPTURE.with_estimate(pars)
    hw = band_halfwidth(pars)
    W = settle_margin(pars, cfg)[1] * hw[3]
    sooner = 0
    for i in range(8):
        d, x3_ref, m = rng.uniform(-3.0, 3.0), rng.uniform(-6.0, 6.0), rng.choice([-1.0, 1.0])
        psi_in = math.asin((W - hw[3]) / (2 * W))
        x, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, rng.uniform(psi_in, 0.49 * math.pi), 1.0 - 1e-9)
        run = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=cfg)
        assert run.time_to_band() == 0.0 and not run.leaves_band_after_entry(), (i, d, x3_ref, m)
        assert run.lqr_active[-1] == 1.0 and run.max_abs_x0() <= ap.x0_hat + 1e-9
        assert np.all(np.abs(run.x[-1] - x_ss)[[0, 2, 3]] <= 0.05 * hw[[0, 2, 3]])
        ref = simulate_abstract(pars, x, x3_ref, d, duration=0.06, config=plain)
        t_on, t_ref = int(np.argmax(run.lqr_active > 0.5)), int(np.argmax(ref.lqr_active > 0.5))
        assert t_on <= t_ref
        sooner += t_on < t_ref
    assert sooner > 0


def test_the_controller_fills_in_its_filters_margin_or_runs_without_the_capture(pars):
    """``deployed_sqtoc_config``: the default gets the error of the cascade's own filter; a
    filter too noisy for the band (the margin leaves < 5 % of it) gives the SQTOC without the
    capture (never a refused drive, never a capture that is not certified); an explicit
    estimate is kept, and the paper's law is left alone."""
    from tscontrol.control.controller import ControllerConfig, current_jitter_std, deployed_sqtoc_config

    cc = ControllerConfig()
    sq = deployed_sqtoc_config(pars, cc)
    assert sq.estimate_std == estimate_std(pars, cc.kalman) and sq.settle_share == 0.95
    assert sq.current_std == current_jitter_std(cc)
    noisy = ControllerConfig(kalman=KalmanConfig(sigma_Te=1.0, sigma_Tl_rate=20.0))
    assert 3 * estimate_std(pars, noisy.kalman) > band_halfwidth(pars)[3]
    sq = deployed_sqtoc_config(pars, noisy)
    assert sq.settle_share == 0.0 and not sq.corner_capture and sq.estimate_std is None
    x = _x_init(pars, 0.0, 0.0, 0.0)
    assert float(sqtoc_function(pars, sq)(x, 0.0, 2.0, 0.0, 0.0, 0.0)[1]) != MODES["capture"]
    given = ControllerConfig(sqtoc=SQTOCConfig(estimate_std=0.01))  # the torque's margin is filled in
    assert deployed_sqtoc_config(pars, given) == dataclasses.replace(given.sqtoc, current_std=current_jitter_std(given))
    given = ControllerConfig(sqtoc=SQTOCConfig(estimate_std=0.01, current_std=0.0))
    assert deployed_sqtoc_config(pars, given) == given.sqtoc
    paper = ControllerConfig(sqtoc=SQTOCConfig.paper())
    assert deployed_sqtoc_config(pars, paper) == paper.sqtoc


def test_the_cli_runs_a_named_preset_and_refuses_another(capsys):
    """``tscontrol simulate step --sqtoc PRESET``: the preset's closed loop (a small step, where
    the settle-aware default enters the band on the swing and the equilibrium preset steers to
    x_ss), and an unknown name exits 2 with one line naming the presets."""
    import json

    from tscontrol.cli import main as cli_main

    times = {}
    for preset in ("settle", "equilibrium"):
        assert cli_main(["simulate", "step", "--plant", "abstract", "--ref", "-9.61", "--from-ref", "-9.95",
                         "--load", "-2.39", "--no-optimal", "--json", "--sqtoc", preset]) == 0
        times[preset] = json.loads(capsys.readouterr().out)["time_to_band"]
    assert times["settle"] < 0.7 * times["equilibrium"], times
    with pytest.raises(SystemExit) as exc:
        cli_main(["simulate", "step", "--plant", "abstract", "--ref", "1", "--sqtoc", "moon"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "settle" in err[-1] and "equilibrium" in err[-1] and "paper" in err[-1]


# ---------------------------------------------------------------- the late capture

def test_late_capture_enters_at_the_band_corner_of_the_sampled_optimum(pars):
    """The small step 0.828 -> 1.077 Nm (``d = -0.545`` Nm), the abstract plant's worst case
    before ``capture_late``: the capture that takes the first swing that fits settled after 12
    samples, one after the admissible sampled settle optimum (11).  Waiting one period longer
    enters with more speed: 10 samples, the lower bound of every sampled loop that settles."""
    from tscontrol.optimal import sampled_limit

    ap = pars.abstract
    x3_from, x3_ref, d = NAMED_STEPS[4]
    case = step_case(pars, x3_ref, x3_from, d)
    b = sampled_limit(pars, case.x_init, case.x3_ref, case.d, target="settle", M=120)
    first = simulate_abstract(pars, case, duration=0.03, config=SQTOCConfig(capture_late=False))
    late = simulate_abstract(pars, case, duration=0.03, config=SQTOCConfig())
    assert round(b.T / ap.h) == 11 and round(first.time_to_band() / ap.h) == 12
    assert round(late.time_to_band() / ap.h) == b.N_lower == 10
    assert not late.leaves_band_after_entry() and late.max_abs_x0() <= ap.x0_hat + 1e-9
    # where the first-fit capture ramps back, the late one expands one more period, then captures
    k = int(np.flatnonzero(first.mode == MODES["capture"])[0])
    assert late.mode[k] == MODES["expansion"] and late.T_e_ref[k] > late.x[k, 0] > first.T_e_ref[k]
    assert late.mode[k + 1] == MODES["capture"]


def test_late_capture_is_never_later_and_its_wait_stays_in_the_capture_region(pars):
    """On 30 seeded small steps and the named steps: the late capture settles no later than the
    capture of the first swing that fits, never leaves the band after entering it, keeps
    ``|x0| <= x0_hat``; and every wait (a period of expansion where the first-fit capture would
    start) ends in the capture or the LQR: on the exact plant the wait never leaves the
    capture's region, so the capture it predicted comes."""
    ap = pars.abstract
    late_cfg, first_cfg = SQTOCConfig(), SQTOCConfig(capture_late=False)
    cases = small_step_cases(pars, 30, 7) + [step_case(pars, r, f, d) for f, r, d in NAMED_STEPS]
    waits = sooner = 0
    for c in cases:
        late = simulate_abstract(pars, c, duration=0.03, config=late_cfg)
        first = simulate_abstract(pars, c, duration=0.03, config=first_cfg)
        assert late.time_to_band() <= first.time_to_band() + 1e-12, c
        sooner += late.time_to_band() < first.time_to_band() - 1e-12
        assert not late.leaves_band_after_entry() and late.max_abs_x0() <= ap.x0_hat + 1e-9
        for k in np.flatnonzero(late.mode[:-1] == MODES["expansion"]):
            o = sqtoc_numeric(pars, late.x[k], c.d, c.x3_ref, late.lqr_active[k - 1] if k else 0.0, 0.0, first_cfg)
            if o["mode"] == MODES["capture"]:  # the late capture waits here
                waits += 1
                j = k + 1
                while late.mode[j] == MODES["expansion"]:
                    j += 1
                assert late.mode[j] in (MODES["capture"], MODES["lqr"]), (c, k)
    assert waits >= 1 and sooner >= 1


def test_a_capture_under_way_goes_on_while_the_state_is_in_the_band(pars, rng):
    """``capture_hold_band`` (opt-in), with the Kalman filter's margin: a braked swing that
    peaks beyond even the margin-free share (where ``capture_hold`` would end it) is not a capture
    that may start, but one under way (``capture_prev = 1``) goes on while the state is in the
    band (``x0``, ``x2``, ``x3``): from there any period of the time-optimal law takes the torque
    out of its band.  Off, the capture ends at once; out of the band it ends either way."""
    off = SQTOCConfig().with_estimate(pars)
    assert not off.capture_hold_band and off.capture_hold == 0.0
    cfg = dataclasses.replace(off, capture_hold_band=True)
    hw = band_halfwidth(pars)
    W = settle_margin(pars, cfg)[1] * hw[3]
    share = cfg.capture_share * hw[3] / W * 1.05 + 0.05  # beyond the margin-free share
    R = W * (1.0 + share)
    psi_in = math.asin((W - hw[3]) / R)  # the swing's rise enters the x3 band here
    n = 0
    for i in range(12):
        d, x3_ref, m = rng.uniform(-3.0, 3.0), rng.uniform(-6.0, 6.0), rng.choice([-1.0, 1.0])
        x, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, rng.uniform(psi_in + 0.05, 0.45 * math.pi), share)
        assert in_band(x, x_ss, hw)[0], i
        on = {prev: sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg, capture_prev=prev)["mode"] for prev in (0.0, 1.0)}
        assert on[1.0] == MODES["capture"] and on[0.0] != MODES["capture"], (i, on)
        assert sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, off, capture_prev=1.0)["mode"] != MODES["capture"], i
        # the same swing before its rise enters the x3 band: a capture under way ends
        before, _ = _on_brake_swing(pars, cfg, x3_ref, d, m, psi_in - 0.05, share)
        assert not in_band(before, x_ss, hw)[0]
        assert sqtoc_numeric(pars, before, d, x3_ref, 0.0, 0.0, cfg, capture_prev=1.0)["mode"] != MODES["capture"], i
        n += 1
    assert n == 12


def test_a_capture_under_way_holds_within_the_margin_free_share(pars, rng):
    """``capture_hold = 3`` (opt-in) with the Kalman filter's margin: a braked swing that peaks up to the
    margin-free share ``capture_share`` of the band (here 1.3 and 1.7 times the pulled-in ``W``)
    is not a capture that may start, but one under way (``capture_prev = 1``) goes on with it;
    beyond the margin-free share it ends.  On the exact plant such a held swing stays in the
    band until the LQR takes over (the hysteresis keeps the region invariant).  (Without the
    in-band hold, ``capture_hold_band``, which would hold the last one too.)"""
    ap = pars.abstract
    cfg = SQTOCConfig(capture_hold=3.0, capture_hold_band=False).with_estimate(pars)
    hw = band_halfwidth(pars)
    W = settle_margin(pars, cfg)[1] * hw[3]
    W_hold = cfg.capture_share * hw[3]
    assert W_hold / W > 1.7
    am = abstract_model(pars)
    for i in range(12):
        d, x3_ref, m = rng.uniform(-3.0, 3.0), rng.uniform(-6.0, 6.0), rng.choice([-1.0, 1.0])
        share = (1.3, 1.7)[i % 2]
        psi_in = math.asin((share * W - hw[3] + W) / (W * (1 + share)))  # well inside the x3 band
        psi = rng.uniform(psi_in, 0.45 * math.pi)
        x, x_ss = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, share)
        assert in_band(x, x_ss, hw)[0]
        start = sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg, capture_prev=0.0)
        held = sqtoc_numeric(pars, x, d, x3_ref, 0.0, 0.0, cfg, capture_prev=1.0)
        assert start["mode"] != MODES["capture"] and held["mode"] == MODES["capture"], (i, share)
        beyond, _ = _on_brake_swing(pars, cfg, x3_ref, d, m, psi, W_hold / W * 1.05 + 0.05)
        assert sqtoc_numeric(pars, beyond, d, x3_ref, 0.0, 0.0, cfg, capture_prev=1.0)["mode"] != MODES["capture"]
        # the held loop on the exact plant (dead-beat inner loop, as simulate_abstract)
        lqr, cap = 0.0, 1.0
        for k in range(400):
            o = sqtoc_numeric(pars, x, d, x3_ref, lqr, 0.0, cfg, capture_prev=cap)
            assert o["mode"] in (MODES["capture"], MODES["lqr"]), (i, k, o["mode"])
            lqr, cap = o["lqr_active"], float(o["mode"] == MODES["capture"])
            u = np.clip(ap.tau0 * (o["T_e_ref"] - x[0]) / ap.h, -ap.u_hat, ap.u_hat)
            x = np.asarray(am.step(x, u, d)).ravel()
            assert in_band(x, x_ss, hw)[0], (i, k)
            if lqr:
                break
        assert lqr == 1.0, i
