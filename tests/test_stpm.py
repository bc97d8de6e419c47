"""STPM (switching-time NLP on Ipopt): analytic optima first, then the abstract model."""

import math

import numpy as np
import pytest

from tscontrol.cases import generate_cases, step_case
from tscontrol.params import DrivePars
from tscontrol.errors import InfeasibleTargetError, SolverError, UnreachableReferenceError
from tscontrol.optimal import AbstractSTPM, SwitchingTimeProblem, sampled_limit
from tscontrol.optimal.flows import lti_flow
from tscontrol.optimal.result import merge_arcs
from tscontrol.optimal.verify import simulate_ivp, simulate_lti
from tscontrol.targets import band_halfwidth


@pytest.fixture(scope="module")
def stpm(pars):
    return AbstractSTPM(pars)


# ----------------------------------------------------------------- analytic optima
@pytest.mark.parametrize("L, a", [(1.0, 1.0), (2.5, 0.4)])
def test_double_integrator_rest_to_rest(L, a):
    """x'' = u, |u| <= a, rest to rest over L: T = 2 sqrt(L/a), one switch at half time."""
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0])
    flow = lti_flow(A, B, dt_max=20.0)
    prob = SwitchingTimeProblem(flow, 3, target="point")
    controls = np.array([[a], [-a], [a]])  # one redundant arc
    raw = prob.solve([0.0, 0.0], [0.0], [L, 0.0], [0.3, 0.3, 0.3], controls)
    assert raw.success
    T = 2 * math.sqrt(L / a)
    assert raw.T == pytest.approx(T, rel=1e-8)
    assert raw.durations[:2] == pytest.approx([T / 2, T / 2], rel=1e-7)
    assert raw.durations[2] < 1e-8
    d, u = merge_arcs(raw.durations, controls)
    assert len(d) == 2 and u.ravel().tolist() == [a, -a]


def test_double_integrator_with_a_speed_limit_and_free_controls():
    """|x'| <= v_max as a path constraint (sub-nodes, multiple shooting): T = L/v_max + v_max/a;
    free arc controls in [-a, a] end at their bounds."""
    import casadi as ca

    L, a, vmax = 4.0, 1.0, 1.0
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0])
    x = ca.SX.sym("x", 2)
    speed = ca.Function("v", [x], [x[1]])
    prob = SwitchingTimeProblem(lti_flow(A, B, dt_max=20.0), 3, target="point", path=speed, path_lb=[-vmax],
                                path_ub=[vmax], n_sub=2, multiple_shooting=True)
    raw = prob.solve([0.0, 0.0], [0.0], [L, 0.0], [0.5, 2.0, 0.5], np.array([[a], [0.0], [-a]]))
    assert raw.success and raw.T == pytest.approx(L / vmax + vmax / a, rel=1e-7)
    free = SwitchingTimeProblem(lti_flow(A, B, dt_max=20.0), 2, target="point", free_controls=True,
                                u_lb=[-a], u_ub=[a])
    raw = free.solve([0.0, 0.0], [0.0], [L, 0.0], [1.0, 1.0], np.array([[0.5], [-0.5]]))
    assert raw.success and raw.T == pytest.approx(2 * math.sqrt(L / a), rel=1e-6)
    assert raw.controls.ravel() == pytest.approx([a, -a], abs=1e-6)


def test_harmonic_oscillator_switches_every_half_period():
    """y'' + w^2 y = u, |u| <= 1: inner arcs of the optimal control last exactly pi/w.

    The initial state is built backwards from the origin with arcs (t1, pi/w, pi/w, t4),
    which is a PMP extremal of a normal linear system, hence time-optimal.
    """
    w = 3.0
    A, B = np.array([[0.0, 1.0], [-(w**2), 0.0]]), np.array([0.0, 1.0])
    t1, t4 = 0.4, 0.7
    arcs = np.array([t1, np.pi / w, np.pi / w, t4])
    u = np.array([[1.0], [-1.0], [1.0], [-1.0]])
    _, Xb = simulate_lti(-A, -B, np.zeros(2), [0.0, 0.0], arcs[::-1], u[::-1], 0.0, n_per_arc=1)
    x_init = Xb[-1]
    prob = SwitchingTimeProblem(lti_flow(A, B, dt_max=5.0), 6, target="point", solver_options={"ipopt.tol": 1e-12})
    ctrl = np.array([[1.0], [-1.0], [1.0], [-1.0], [1.0], [-1.0]])
    raw = prob.solve(x_init, [0.0], [0.0, 0.0], [0.5, 1.0, 1.0, 0.5, 0.05, 0.05], ctrl)
    assert raw.success
    dur, _ = merge_arcs(raw.durations, ctrl, zero_arc=1e-7)
    assert dur == pytest.approx(arcs, abs=1e-6)
    assert raw.T == pytest.approx(arcs.sum(), rel=1e-9)


def test_lti_flow_is_the_matrix_exponential(pars):
    from tscontrol.models import abstract_model

    am = abstract_model(pars)
    F = lti_flow(am.A, am.B, am.E, dt_max=0.05)
    x = np.array([3.0, -20.0, 40.0, 1.0])
    for dt in (1e-5, 2e-3, 0.04):
        ref = np.asarray(am.S(dt, x, 1.5, 200.0)).ravel()
        assert np.allclose(np.asarray(F(dt, x, 200.0, 1.5)).ravel(), ref, rtol=1e-11, atol=1e-9)


# ----------------------------------------------------------------- abstract model
def test_fig4_step_structure_and_holds_on_the_limit(stpm, pars):
    """Rest-to-rest 0 -> -7.3 Nm: expansion, hold, rollback, hold, contraction (section 3)."""
    a = pars.abstract
    r = stpm.solve(step_case(pars, -7.3).x_init, -7.3, 0.0, target="point")
    assert r.success and r.structure == "-u, 0, +u, 0, -u"
    assert r.terminal_error < 1e-7 and r.max_constraint_violation == 0.0
    # ramps are full swings between the limits, holds sit on the limit
    assert r.durations[0] == pytest.approx(a.tau0 * a.x0_hat / a.u_hat, rel=1e-7)
    assert r.durations[2] == pytest.approx(2 * a.tau0 * a.x0_hat / a.u_hat, rel=1e-7)
    x_hold = r.sample(r.switch_times[0] + 0.5 * r.durations[1])
    assert x_hold[0, 0] == pytest.approx(-a.x0_hat, rel=1e-9)
    t, X = r.trajectory(200)
    assert np.all(np.abs(X[:, 0]) <= a.x0_hat * (1 + 1e-9))
    assert np.allclose(X[-1], r.x_ss, atol=1e-6 * 2 * a.r)
    assert r.switch_times == pytest.approx(np.cumsum(r.durations)[:-1])


def test_small_step_has_no_holds(stpm, pars):
    c = step_case(pars, 0.6, x3_from=0.0)
    r = stpm.solve(c.x_init, c.x3_ref, c.d, target="point")
    assert r.structure == "+u, -u, +u"
    assert np.max(np.abs(r.trajectory(100)[1][:, 0])) < pars.abstract.x0_hat


@pytest.mark.parametrize("target", ["band", "point"])
def test_stpm_is_below_and_within_one_sample_of_the_sampled_limit(stpm, pars, target):
    """T_STPM <= N* h (a ZOH control is an admissible continuous one) and N* h - T_STPM < ~h."""
    for c in generate_cases(pars, 6, seed=11):
        r = stpm.solve(c.x_init, c.x3_ref, c.d, target=target)
        s = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target=target, N_hint=math.ceil(r.T / pars.h))
        assert r.success and s.status == "Optimal"
        assert r.T <= s.T + 1e-12
        assert s.T - r.T < 1.5 * pars.h
        # the LP's control really reaches the target in N samples, within |x0| <= x0_hat
        dev = np.abs(s.x[-1] - r.x_ss)
        if target == "band":
            assert np.all(dev <= band_halfwidth(pars) * (1 + 1e-6))
        assert np.all(np.abs(s.x[:, 0]) <= pars.abstract.x0_hat * (1 + 1e-9))
        assert np.all(np.abs(s.u) <= pars.abstract.u_hat * (1 + 1e-9))


def test_band_is_reached_before_the_point(stpm, pars):
    c = generate_cases(pars, 1, seed=5)[0]
    band = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
    point = stpm.solve(c.x_init, c.x3_ref, c.d, target="point")
    assert band.T < point.T
    x_end = band.sample(band.T)[0]
    assert np.all(np.abs(x_end - band.x_ss) <= band_halfwidth(pars) * (1 + 1e-6))


def test_verification_with_dop853_agrees(pars, stpm):
    ivp = AbstractSTPM(pars, verify="DOP853")
    c = generate_cases(pars, 2, seed=2)[1]
    r1 = stpm.solve(c.x_init, c.x3_ref, c.d, target="point")
    r2 = ivp.solve(c.x_init, c.x3_ref, c.d, target="point")
    assert r2.verification == "DOP853" and r2.success
    assert r2.T == pytest.approx(r1.T, rel=1e-9)
    assert np.allclose(r2.x_final, r1.x_final, atol=1e-6)
    am = stpm.am
    t, X = simulate_ivp(lambda x, u, d: am.A @ x + am.B * u[0] + am.E * d, c.x_init, r1.durations, r1.controls, c.d)
    assert np.allclose(X[-1], r1.x_final, rtol=1e-8, atol=1e-7)


def test_no_verified_start_raises_with_ipopt_status(pars):
    weak = AbstractSTPM(pars, max_starts=2, solver_options={"ipopt.max_iter": 1})
    with pytest.raises(SolverError) as err:
        weak.solve(step_case(pars, -7.3).x_init, -7.3, 0.0, target="point")
    assert err.value.status == "Maximum_Iterations_Exceeded"
    assert err.value.residual > 0


def test_bad_cases_raise_documented_errors(stpm, pars):
    a = pars.abstract
    with pytest.raises(UnreachableReferenceError):
        stpm.solve(np.zeros(4), 12.0, 0.0)
    with pytest.raises(InfeasibleTargetError, match="invariant"):
        stpm.solve([0.0, 30.0, 0.0, 0.0], 1.0, 0.0)
    with pytest.raises(InfeasibleTargetError, match="limit"):
        stpm.solve([1.2 * a.x0_hat, 0.0, 0.0, 0.0], 1.0, 0.0)


def test_already_in_band_is_trivial(stpm, pars):
    c = step_case(pars, 2.0, x3_from=2.05)
    r = stpm.solve(c.x_init, 2.0, 0.0, target="band")
    assert r.T == 0.0 and r.status == "Trivial" and r.structure == "(none)"
    assert stpm.solve(c.x_init, 2.0, 0.0, target="point").T > 0


def test_results_are_plain_data(stpm, pars):
    import json

    r = stpm.solve(generate_cases(pars, 1, seed=0)[0].x_init, 1.0, 0.5)
    d = json.loads(json.dumps(r.to_dict()))
    for k in ("T", "durations", "controls", "switch_times", "structure", "status", "terminal_error",
              "max_constraint_violation", "solve_time"):
        assert k in d
    assert sum(d["durations"]) == pytest.approx(d["T"])


def test_early_stop_matches_the_two_start_optimum(pars):
    """A first start that converges and verifies is returned alone (band and point); its T is
    the two-start optimum's to 1e-9 (measured: 6.2e-10 at worst on 1000 cases, docs/performance.md)."""
    import tscontrol.optimal.stpm as stpm_mod

    early, full = AbstractSTPM(pars), AbstractSTPM(pars, early_stop=False)
    for c in generate_cases(pars, 4, seed=3):
        for target in ("band", "point"):
            stpm_mod._MEMO.clear()
            a = early.solve(c.x_init, c.x3_ref, c.d, target=target)
            b = full.solve(c.x_init, c.x3_ref, c.d, target=target)
            assert a.success and b.success
            assert a.n_starts_tried == 1 and b.n_starts_tried >= 2
            assert a.T == pytest.approx(b.T, rel=1e-9, abs=0)


#: Drive 10 of ``benchmarks/bench_drives.py`` (seed 0): its torque slews across its range in
#: 1.07 shaft periods (Table 1: 0.061).
SLOW_SLEW = DrivePars(p=2, r_s=0.7426566016245935, psi_m=0.07845473328901764, L_d=0.0143312965168229,
                      L_q=0.014444290881475355, J_m=0.005408825350750501, J_l=0.006114440593727526,
                      c=286.1432463477436, h=0.00010079510023564281, v_dc=307.995864761786,
                      I_max=116.76447636539984)


def test_early_stop_is_off_where_the_torque_slews_slowly_against_the_shaft():
    """On a drive whose torque needs about a shaft period to slew across its range the first
    start of a step from rest is a local optimum 6.2x the optimum (a first arc of the wrong
    sign); the default solver does not stop there, and its band optimum is the settle
    optimum's (which reaches the band at that time and stays)."""
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal.stpm import EARLY_STOP_SLEW_RATIO, torque_slew_ratio

    assert torque_slew_ratio(DrivePars()) == pytest.approx(0.0612, abs=1e-4)
    assert torque_slew_ratio(DrivePars()) < EARLY_STOP_SLEW_RATIO
    assert AbstractSTPM(DrivePars()).early_stop
    assert torque_slew_ratio(SLOW_SLEW) == pytest.approx(1.074, abs=1e-3)
    default, early = AbstractSTPM(SLOW_SLEW), AbstractSTPM(SLOW_SLEW, early_stop=True)
    assert not default.early_stop
    x_rest = np.asarray(steady_state(SLOW_SLEW.abstract, 0.0, 0.0), float)
    r = default.solve(x_rest, -4.254, 0.0, target="band")
    r_early = early.solve(x_rest, -4.254, 0.0, target="band")
    assert r.success and r_early.success
    assert r.T == pytest.approx(9.393e-3, rel=1e-3)
    assert r_early.T > 5 * r.T and r_early.n_starts_tried == 1
    s = default.solve(x_rest, -4.254, 0.0, target="settle")
    assert r.T <= s.T * (1 + 1e-6)


def test_results_are_remembered_bit_for_bit_and_never_depend_on_history(pars):
    """A second band or point call for the same case comes from the memo, bit for bit, as a copy
    (a caller cannot spoil it); a band call after a settle solve (which solved band and point
    with all starts for its own starts) returns what it returns in a fresh process, bit for bit;
    an identically configured solver shares the memo, a differently configured one does not."""
    import tscontrol.optimal.stpm as stpm_mod

    c = generate_cases(pars, 2, seed=5)[1]
    stpm_mod._MEMO.clear()
    fresh = {t: AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d, target=t) for t in ("band", "point")}
    assert all(r.n_starts_tried == 1 for r in fresh.values())  # early stop
    stpm_mod._MEMO.clear()
    a = AbstractSTPM(pars)
    a.solve(c.x_init, c.x3_ref, c.d, target="settle")
    assert len(stpm_mod._MEMO) == 2  # its band and point starts, all starts (a settle call is not remembered)
    got = {t: a.solve(c.x_init, c.x3_ref, c.d, target=t) for t in ("band", "point")}
    assert len(stpm_mod._MEMO) == 4  # early-stopped solves are not served the full ones
    for t in ("band", "point"):
        assert got[t].T == fresh[t].T and np.array_equal(got[t].raw_durations, fresh[t].raw_durations)
    got["band"].raw_durations[:] = -1.0  # a caller's change stays in its copy
    again = AbstractSTPM(pars).solve(c.x_init, c.x3_ref, c.d, target="band")
    assert len(stpm_mod._MEMO) == 4  # a hit, shared by an identically configured solver
    assert np.array_equal(again.raw_durations, fresh["band"].raw_durations)
    AbstractSTPM(pars, band=0.02).solve(c.x_init, c.x3_ref, c.d, target="band")
    assert len(stpm_mod._MEMO) == 5  # another configuration: no sharing


def test_retry_ladder_after_a_failure(pars):
    """A strongly oscillating start that 7 arcs cannot reach (Ipopt: Infeasible_Problem_Detected)
    is solved with more arcs (the ladder 11, 15, 21, tried only after the failure), verified."""
    from tscontrol.models import abstract_model

    x, x3_ref, d = [-2.351734510113022, -87.04073512784166, 59.597299846011026, 21.148057049024597], 1.4878106301917846, -5.66929064108318
    s = AbstractSTPM(pars)
    with pytest.raises(SolverError):
        s._solve_arcs(x, x3_ref, d, "point")  # the default 7 arcs alone
    r = s.solve(x, x3_ref, d, target="point")
    assert r.success and len(r.raw_durations) == 11
    am, a = abstract_model(pars), pars.abstract
    xk = np.array(x)
    for dt, u in zip(r.durations, r.controls):  # the closed form eq. (18), arc by arc
        xk = np.asarray(am.S(dt, xk, d, u)).ravel()
        assert abs(xk[0]) <= a.x0_hat * (1 + 1e-6)
    err = np.abs(xk - am.x_ss(x3_ref, d))
    assert np.all(err[[0, 2, 3]] <= 1e-5 * np.array([a.x0_hat, a.r, a.x0_hat]))
