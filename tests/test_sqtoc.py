"""The SQTOC function: interface, each mode and transition, constraint handling, geometry, robustness."""

import math

import casadi as ca
import numpy as np
import pytest

from tscontrol.cases import step_case
from tscontrol.control.lqr import lqr_design
from tscontrol.control.sqtoc import MODES, SQTOCConfig, _Geometry, sqtoc_function, sqtoc_numeric
from tscontrol.models import abstract_model
from tscontrol.sim.abstract_loop import simulate_abstract


@pytest.fixture(scope="module")
def fig4(pars):
    """Closed loop of the Fig. 4 step (0 -> -7.3 Nm) and the SQTOC outputs at each sample."""
    case = step_case(pars, -7.3, 0.0)
    run = simulate_abstract(pars, case, duration=0.012)
    f = sqtoc_function(pars)
    n = len(run.mode)
    fm = f.map(n)
    prev = np.concatenate([[0.0], run.lqr_active[:-1]])
    cap = np.concatenate([[0.0], (run.mode[:-1] == MODES["capture"]).astype(float)])
    out = fm(run.x[:-1].T, 0.0, -7.3, prev, 0.0, cap)
    names = f.name_out()
    res = {k: np.asarray(v) for k, v in zip(names, out)}
    return run, res


def _samples(fig4, mode):
    run, res = fig4
    idx = np.flatnonzero(res["mode"].ravel() == MODES[mode])
    assert idx.size, f"no {mode} sample in the Fig. 4 run"
    return run, res, idx


def test_interface(pars):
    f = sqtoc_function(pars)
    assert f.name() == "sqtoc"
    assert f.name_in() == ["x", "d", "x3_ref", "lqr_prev", "omega_m", "capture_prev"]
    assert f.name_out()[:3] == ["T_e_ref", "mode", "lqr_active"]
    assert {"x_e", "x_r", "x_e0", "x_r0", "x_em", "x_rm"} <= set(f.name_out())
    assert isinstance(f, ca.Function) and f.is_a("SXFunction")
    assert len(set(MODES.values())) == len(MODES) >= 5
    # pure SX: the C generator accepts it with no external calls
    src = ca.CodeGenerator("sqtoc_test.c")
    src.add(f)
    assert "external" not in src.dump()


def test_step_up_starts_with_positive_actuation(pars):
    """Eq. (33) with its sign corrected: below Gamma_23 -> u_e = +u_hat (a step up raises T_e)."""
    a = pars.abstract
    am = abstract_model(pars)
    x = am.x_ss(0.0, 0.0)
    o = sqtoc_numeric(pars, x, 0.0, 3.0, config=SQTOCConfig(band_aim=0.0))
    assert o["gamma_x3"] == pytest.approx(3.0)  # Gamma_23(0) = x3_ref
    o = sqtoc_numeric(pars, x, 0.0, 3.0)
    assert o["u_e"] == pytest.approx(a.u_hat)
    assert o["mode"] == MODES["expansion"]
    assert o["T_e_ref"] == pytest.approx(x[0] + a.u_hat * a.h / a.tau0)
    o = sqtoc_numeric(pars, x, 0.0, -3.0)
    assert o["u_e"] == pytest.approx(-a.u_hat)
    assert o["T_e_ref"] == pytest.approx(x[0] - a.u_hat * a.h / a.tau0)


def test_fig4_visits_the_paper_sequence(fig4):
    """Expansion, hold at the limit, rollback (with blending at the switch), contraction, LQR."""
    run, res = fig4
    modes = res["mode"].ravel().astype(int)
    order = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    inv = {v: k for k, v in MODES.items()}
    names = [inv[m] for m in order]
    assert names[0] == "expansion" and names[1] == "saturation"
    assert names.index("blended") < names.index("rollback")
    assert names[-1] == "lqr"
    assert np.allclose(res["T_e_ref"].ravel(), run.T_e_ref)


def test_expansion_mode(fig4, pars):
    a = pars.abstract
    run, res, idx = _samples(fig4, "expansion")
    for k in idx:
        s = np.sign(res["u_e"][0, k])
        assert res["miss"][0, k] <= 0  # the u_e plan does not cross Gamma_23
        assert res["T_e_ref"][0, k] == pytest.approx(run.x[k, 0] + s * a.u_hat * a.h / a.tau0)


def test_saturation_mode_cuts_the_expansion_at_the_limit(fig4, pars):
    """Section 4.2: the expansion actuation is cut to the exact value that reaches +-x0_hat."""
    a = pars.abstract
    run, res, idx = _samples(fig4, "saturation")
    for k in idx:
        s = np.sign(res["u_e"][0, k])
        assert abs(run.x[k, 0] + s * a.u_hat * a.h / a.tau0) > a.x0_hat - 1e-9
        assert res["T_e_ref"][0, k] == pytest.approx(s * a.x0_hat)
        assert res["x_e"][0, k] == pytest.approx(s * a.x0_hat)


def test_rollback_mode(fig4, pars):
    a = pars.abstract
    run, res, idx = _samples(fig4, "rollback")
    for k in idx:
        s = np.sign(res["u_e"][0, k])
        assert np.all(res["miss"][:, k] > 0)  # even -u_e crosses
        expected = np.clip(run.x[k, 0] - s * a.u_hat * a.h / a.tau0, -a.x0_hat, a.x0_hat)
        assert res["T_e_ref"][0, k] == pytest.approx(expected)


def test_blended_mode_is_the_linear_combination_landing_on_gamma(fig4, pars):
    a = pars.abstract
    run, res, idx = _samples(fig4, "blended")
    for k in idx:
        s = np.sign(res["u_e"][0, k])
        m_e, m_0, m_m = res["miss"][:, k]
        assert m_e > 0 and (m_0 <= 0 or m_m <= 0)
        lo, hi = (0.0, 1.0) if m_0 <= 0 else (-1.0, 0.0)
        m1, m2 = (m_e, m_0) if m_0 <= 0 else (m_0, m_m)
        # alpha/u_hat interpolates the two plans at the zero of the miss
        frac_expected = (hi - (hi - lo) * m1 / (m1 - m2)) * s
        alpha = res["alpha"][0, k] / a.u_hat
        assert alpha == pytest.approx(frac_expected, abs=1e-9)
        assert res["T_e_ref"][0, k] == pytest.approx(run.x[k, 0] + res["alpha"][0, k] * a.h / a.tau0)


def test_blending_off_gives_bang_bang(pars):
    """The paper's law with the band aim (no settle capture, which ends the step on its own)."""
    case = step_case(pars, -7.3, 0.0)
    r_on = simulate_abstract(pars, case, duration=0.01, config=SQTOCConfig.equilibrium())
    r_off = simulate_abstract(pars, case, duration=0.01, config=SQTOCConfig.equilibrium(blending=False))
    assert MODES["blended"] not in set(r_off.mode)
    assert MODES["blended"] in set(r_on.mode)
    # the sub-sample switch recovered by blending is worth at least one period here
    assert r_on.time_to_band() <= r_off.time_to_band() - 0.5 * pars.h


def test_reversal_mode(pars):
    """x2 drives x3 away from its reference (the u_e = u_r case): T_e* = sgn(u_e) x0_hat."""
    a = pars.abstract
    am = abstract_model(pars)
    x = am.x_ss(0.0, 0.0).copy()
    x[2] = -30.0  # shaft speed difference pulling T_s down, reference above
    o = sqtoc_numeric(pars, x, 0.0, 4.0)
    assert o["mode"] == MODES["reversal"]
    assert o["T_e_ref"] == pytest.approx(a.x0_hat)
    o = sqtoc_numeric(pars, x, 0.0, 4.0, config=SQTOCConfig(reversal=False))
    assert o["mode"] == MODES["expansion"]


def test_lqr_mode_and_hysteresis(pars):
    a = pars.abstract
    lq = lqr_design(pars)
    am = abstract_model(pars)
    x3_ref, d = 2.0, 0.5
    xss = am.x_ss(x3_ref, d)
    o = sqtoc_numeric(pars, xss, d, x3_ref, 0.0)
    assert o["mode"] == MODES["lqr"] and o["lqr_active"] == 1.0
    assert o["T_e_ref"] == pytest.approx(xss[0])
    c = lq.c_value(xss[0])
    assert o["lqr_c_in"] == pytest.approx(c) and o["lqr_c_in"] < o["lqr_c_out"]
    # a state between the entry and exit levels: LQR only if it was active before
    e_dir = np.array([0.0, 1.0, 0.0])
    lev = 0.5 * (o["lqr_c_in"] + o["lqr_c_out"])
    e = e_dir * math.sqrt(lev / (e_dir @ lq.P @ e_dir))
    x = xss + np.array([e[0], a.k1 * (e[0] - a.sigma * e[2]), e[1], e[2]])
    assert sqtoc_numeric(pars, x, d, x3_ref, 1.0)["lqr_active"] == 1.0
    assert sqtoc_numeric(pars, x, d, x3_ref, 0.0)["lqr_active"] == 0.0
    assert sqtoc_numeric(pars, x, d, x3_ref, 1.0)["T_e_ref"] == pytest.approx(xss[0] - lq.K @ e)
    assert sqtoc_numeric(pars, x, d, x3_ref, 0.0, config=SQTOCConfig(use_lqr=False))["lqr_active"] == 0.0


def test_landing_angle_eqs_43_45(pars):
    """The rollback lands on the contraction circle (centre (x1_ss, s r), radius r), on Gamma's half,
    at the first such angle."""
    a = pars.abstract
    w = a.omega_c
    x = ca.SX.sym("x", 4)
    s_ = ca.SX.sym("s")
    d = 1.0
    geo = _Geometry(a, d, 2.0)
    f = ca.Function("land", [x, s_], [geo.landing_angle(x, s_)])
    am = abstract_model(pars)
    ts = np.linspace(0, 2 * math.pi, 2001)
    Smap = am.S.map(len(ts))
    rng = np.random.default_rng(1)
    x1_ss = -a.k_d / w * d
    n_land = 0
    for _ in range(40):
        s = rng.choice([-1.0, 1.0])
        xe = np.array([0.0, x1_ss + rng.uniform(-2, 2) * a.r, rng.uniform(-2, 2) * a.r, 0.0])
        phi = float(f(xe, s))
        traj = np.asarray(Smap(ts / w, xe, d, -s * a.u_hat)).T
        dist = np.hypot(traj[:, 1] - x1_ss, traj[:, 2] - s * a.r) - a.r
        ok_half = s * (traj[:, 1] - x1_ss) <= 1e-9 * a.r
        if phi >= 1e5:
            # no landing: the rollback circle never meets Gamma's half of the contraction circle
            crossing = np.flatnonzero((np.sign(dist[1:]) != np.sign(dist[:-1])) & ok_half[1:])
            assert crossing.size == 0
            continue
        n_land += 1
        xl = np.asarray(am.S(phi / w, xe, d, -s * a.u_hat)).ravel()
        assert math.hypot(xl[1] - x1_ss, xl[2] - s * a.r) == pytest.approx(a.r, abs=1e-6 * a.r)
        assert s * (xl[1] - x1_ss) <= 1e-6 * a.r
        before = ts < phi - 0.01
        assert not np.any((np.abs(dist[before]) < 1e-4 * a.r) & ok_half[before])
    assert n_land >= 5


@pytest.mark.parametrize("x3_ref", [3.0, -3.0])
def test_rollback_cut_at_torque_limit_eq_46(pars, x3_ref):
    """When x0 reaches -sgn(u_e) x0_hat before landing, x_r sits exactly on the limit.

    At rest with the torque already at 95 % of the limit against the step, the rollback
    (u = -u_e) reaches the opposite limit after t_c of eq. (46), before it lands on Gamma:
    t_r is cut to t_c and x_r[0] = -sgn(u_e) x0_hat.
    """
    a = pars.abstract
    am = abstract_model(pars)
    x = np.asarray(am.x_ss(0.0, 0.0), float).ravel()
    x[0] = -0.95 * np.sign(x3_ref) * a.x0_hat
    o = sqtoc_numeric(pars, x, 0.0, x3_ref)
    s = np.sign(o["u_e"])
    assert s == np.sign(x3_ref)
    # eq. (46) at the expansion prediction x_e, rollback at the rate u_hat / tau0
    t_c = a.tau0 * (s * o["x_e"][0] + a.x0_hat) / a.u_hat
    # uncut, the rollback would run until it lands on the final-arc circle (eqs. (43)-(45))
    geo = _Geometry(a, 0.0, x3_ref - s * SQTOCConfig().band_aim)
    t_land = float(ca.Function("t", [], [geo.landing_angle(ca.DM(o["x_e"]), s)])()["o0"]) / a.omega_c
    assert 0.0 < t_c < 0.9 * t_land  # the cut applies on this input
    assert o["t_r"] == pytest.approx(t_c, rel=1e-12)
    assert o["x_r"][0] == pytest.approx(-s * a.x0_hat, rel=1e-12)
    # and x_r is the closed-form rollback eq. (18) over t_c
    np.testing.assert_allclose(o["x_r"], np.asarray(geo.S(t_c, ca.DM(o["x_e"]), -s * a.u_hat)).ravel(),
                               rtol=1e-12, atol=1e-12 * a.r)


def test_back_emf_variant(pars):
    a = pars.abstract
    am = abstract_model(pars)
    x = am.x_ss(0.0, 0.0)
    plain = SQTOCConfig.equilibrium()
    cfg = SQTOCConfig.equilibrium(back_emf=True)
    assert SQTOCConfig().back_emf and not plain.back_emf and not SQTOCConfig.paper().back_emf
    o0 = sqtoc_numeric(pars, x, 0.0, 3.0, omega_m=0.0, config=cfg)
    assert o0["T_e_ref"] == pytest.approx(sqtoc_numeric(pars, x, 0.0, 3.0, config=plain)["T_e_ref"])
    w_m = 400.0  # back-EMF 90 V: less voltage left for raising the torque
    o1 = sqtoc_numeric(pars, x, 0.0, 3.0, omega_m=w_m, config=cfg)
    assert o1["u_e"] == pytest.approx(a.u_hat - w_m * pars.psi_m)
    assert o1["T_e_ref"] < o0["T_e_ref"]
    # without the variant omega_m is ignored
    assert sqtoc_numeric(pars, x, 0.0, 3.0, omega_m=w_m, config=plain)["T_e_ref"] == pytest.approx(o0["T_e_ref"])


def test_finite_bounded_output_over_a_large_box(pars):
    """Property: any input, finite or not, gives a finite T_e_ref in [-x0_hat, x0_hat]."""
    a = pars.abstract
    rng = np.random.default_rng(7)
    n = 4000
    X = np.vstack([
        rng.uniform(-3, 3, n) * a.x0_hat,
        rng.uniform(-3, 3, n) * a.r,
        rng.uniform(-3, 3, n) * a.r,
        rng.uniform(-3, 3, n) * a.x0_hat,
    ])
    d = rng.uniform(-20, 20, n)
    ref = rng.uniform(-30, 30, n)
    prev = rng.integers(0, 2, n).astype(float)
    wm = rng.uniform(-2000, 2000, n)
    # sprinkle non-finite and wild values
    bad = rng.choice([np.nan, np.inf, -np.inf, 1e12, -1e300], size=(4, 200))
    X[:, :200] = bad
    d[200:260] = np.nan
    ref[260:320] = np.inf
    prev[320:380] = np.nan
    wm[380:440] = np.nan
    for cfg in (SQTOCConfig(), SQTOCConfig(back_emf=True)):
        fm = sqtoc_function(pars, cfg).map(n)
        T, mode = (np.asarray(v).ravel() for v in fm(X, d, ref, prev, wm, prev[::-1])[:2])
        assert np.all(np.isfinite(T))
        assert np.all(np.abs(T) <= a.x0_hat * (1 + 1e-12))
        assert set(np.rint(mode).astype(int)) <= set(MODES.values())


def test_band_aim_moves_only_the_aim_point(pars):
    """The equilibrium preset's band_aim: far from the reference the SQTOC aims at x3_ref -+
    band_aim; 0 is the paper (and the settle-aware default, whose capture needs no aim)."""
    am = abstract_model(pars)
    x = am.x_ss(0.0, 0.0)
    cfg0, cfg = SQTOCConfig.paper(), SQTOCConfig.equilibrium()
    assert cfg.band_aim == 0.05 and SQTOCConfig().band_aim == 0.0
    assert sqtoc_numeric(pars, x, 0.0, 3.0, config=cfg0)["gamma_x3"] == pytest.approx(3.0)
    assert sqtoc_numeric(pars, x, 0.0, 3.0, config=cfg)["gamma_x3"] == pytest.approx(3.0 - 0.05)
    assert sqtoc_numeric(pars, x, 0.0, -3.0, config=cfg)["gamma_x3"] == pytest.approx(-3.0 + 0.05)
    # inside the ball the aim is the state's own x3; the LQR region stays centred at x_ss
    xs = am.x_ss(2.0, 0.0)
    o = sqtoc_numeric(pars, xs, 0.0, 2.0, config=cfg)
    assert o["lqr_level"] == pytest.approx(0.0, abs=1e-12) and o["mode"] == MODES["lqr"]


def test_back_emf_gamma_uses_the_available_voltage(pars):
    """Back-EMF variant: Gamma's x2 >= 0 branch is the backward trajectory with u = u_hat - omega_m psi_m."""
    a = pars.abstract
    am = abstract_model(pars)
    w_m = 300.0
    u_up = a.u_hat - w_m * pars.psi_m
    cfg = SQTOCConfig.paper(back_emf=True)
    xss = am.x_ss(1.0, 0.0)
    for t in (3e-4, 6e-4):  # the ramp to -x0_hat takes 0.8 ms here
        x = np.asarray(am.S(-t, xss, 0.0, u_up)).ravel()  # on the final arc of the slower branch
        assert x[2] > 0
        o = sqtoc_numeric(pars, x, 0.0, 1.0, omega_m=w_m, config=cfg)
        assert o["gamma_x3"] == pytest.approx(x[3], abs=1e-9)
        o_sym = sqtoc_numeric(pars, x, 0.0, 1.0, config=SQTOCConfig.paper())
        assert abs(o_sym["gamma_x3"] - x[3]) > 1e-4  # the symmetric Gamma is elsewhere
