"""Property-based tests over a state box far larger than normal operation (issue 8).

The online functions must never produce a non-finite or out-of-range output, whatever the
state, and the STPM must raise its documented exception on an invalid case and verify its
answer on a valid one.
"""

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tscontrol import DrivePars
from tscontrol.control.controller import Controller
from tscontrol.control.kalman import kalman_function
from tscontrol.control.ptc import ptc_function
from tscontrol.control.sqtoc import MODES, sqtoc_function
from tscontrol.errors import InfeasibleTargetError, SolverError, UnreachableReferenceError

PARS = DrivePars()
A = PARS.abstract
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def num(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@pytest.fixture(scope="module")
def sqtoc():
    return sqtoc_function(PARS)


@SETTINGS
@given(
    x0=num(-3 * A.x0_hat, 3 * A.x0_hat), x1=num(-5e3, 5e3), x2=num(-5e3, 5e3), x3=num(-60, 60),
    d=num(-20, 20), x3_ref=num(-30, 30), lqr_prev=st.sampled_from([0.0, 1.0]), omega_m=num(-3e3, 3e3),
)
def test_sqtoc_output_is_finite_bounded_with_a_valid_mode(sqtoc, x0, x1, x2, x3, d, x3_ref, lqr_prev, omega_m):
    out = sqtoc(x=[x0, x1, x2, x3], d=d, x3_ref=x3_ref, lqr_prev=lqr_prev, omega_m=omega_m)
    T = float(out["T_e_ref"])
    assert math.isfinite(T) and abs(T) <= A.x0_hat * (1 + 1e-12)
    assert int(float(out["mode"])) in MODES.values() and float(out["mode"]) == int(float(out["mode"]))
    assert float(out["lqr_active"]) in (0.0, 1.0)


@pytest.fixture(scope="module")
def ptc():
    return ptc_function(PARS)


@SETTINGS
@given(
    i_d=num(-40, 40), i_q=num(-40, 40), omega_m=num(-3e3, 3e3), theta=num(-100, 100),
    duty=st.tuples(num(0, 1), num(0, 1), num(0, 1)), T_ref=num(-60, 60), v_dc=num(50, 900),
)
def test_ptc_duty_cycles_are_in_the_unit_interval(ptc, i_d, i_q, omega_m, theta, duty, T_ref, v_dc):
    out = ptc(i_dq=[i_d, i_q], omega_m=omega_m, theta_m=theta, duty_prev=list(duty), T_e_ref=T_ref, v_dc=v_dc)
    dd = np.asarray(out["duty"]).ravel()
    assert np.all(np.isfinite(dd)) and np.all(dd >= 0.0) and np.all(dd <= 1.0)


@pytest.fixture(scope="module")
def kalman():
    return kalman_function(PARS)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), scale=num(0.1, 50.0))
def test_kalman_filter_stays_finite_on_wild_measurements(kalman, seed, scale):
    rng = np.random.default_rng(seed)
    x = np.array([rng.uniform(-3e3, 3e3), rng.uniform(-1e3, 1e3), rng.uniform(-60, 60), rng.uniform(-3e3, 3e3), rng.uniform(-30, 30)])
    P = np.eye(5) * rng.uniform(1e-6, 1e3)
    theta = float(x[1])
    for _ in range(200):
        theta += rng.normal(0.0, scale)  # angle jumps far larger than any real motion
        T_e = rng.uniform(-3 * A.x0_hat, 3 * A.x0_hat)
        out = kalman(x=x, P=P, theta_meas=theta, T_e=T_e)
        x, P = np.asarray(out["x_next"]).ravel(), np.asarray(out["P_next"])
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(P))
    assert np.allclose(P, P.T, rtol=1e-6, atol=1e-9 * np.abs(P).max())
    assert np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) > -1e-9 * np.abs(P).max()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_whole_controller_step_keeps_duties_in_range(seed):
    rng = np.random.default_rng(seed)
    c = Controller(PARS)
    c.reset()
    for _ in range(30):
        i_abc = rng.uniform(-40, 40, 3)
        duty = c.step(i_abc, rng.uniform(-50, 50), rng.uniform(200, 800), rng.uniform(-30, 30))
        assert np.all(np.isfinite(duty)) and np.all((duty >= 0) & (duty <= 1))
        assert np.all(np.isfinite(c.mem))


@pytest.fixture(scope="module")
def stpm():
    from tscontrol.optimal import AbstractSTPM

    return AbstractSTPM(PARS)


@functools.lru_cache(maxsize=None)
def stpm_with_arcs(n_arcs):
    from tscontrol.optimal import AbstractSTPM

    return AbstractSTPM(PARS, n_arcs=n_arcs)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x0=num(-1.2 * A.x0_hat, 1.2 * A.x0_hat), osc=num(0, 120), phase=num(0, 2 * math.pi),
    x3_ref=num(-15, 15), d=num(-6, 6), target=st.sampled_from(["band", "point"]),
)
def test_stpm_verifies_or_raises(stpm, x0, osc, phase, x3_ref, d, target):
    """Invalid cases raise their documented error; valid ones give a solution that
    re-simulates onto the target (never a silent wrong answer, never an error)."""
    from tscontrol.models import abstract_model
    from tscontrol.targets import band_halfwidth

    x1 = -A.k_d / A.omega_c * d + osc * math.cos(phase)
    x2 = osc * math.sin(phase)
    x3 = (x0 - x1 / A.k1) / A.sigma  # on the invariant manifold of eq. (11)
    # the two ways this box leaves the documented domain, decided here from eq. (14) and the
    # torque limit (not by the solver); a sliver around each boundary is left out
    x0_ss = A.sigma * x3_ref - (A.sigma - 1.0) * d
    assume(abs(abs(x0_ss) - A.x0_hat) > 1e-9 * A.x0_hat and abs(abs(x0) - A.x0_hat) > 1e-6 * A.x0_hat)
    if abs(x0_ss) > A.x0_hat:
        with pytest.raises(UnreachableReferenceError):
            stpm.solve([x0, x1, x2, x3], x3_ref, d, target=target)
        return
    if abs(x0) > A.x0_hat:
        with pytest.raises(InfeasibleTargetError):
            stpm.solve([x0, x1, x2, x3], x3_ref, d, target=target)
        return
    # a valid case: a verified solution.  The default 7 arcs are too few for some strongly
    # oscillating starts (measured: SolverError, Infeasible_Problem_Detected, on 13 of 800
    # uniform valid cases of this box, all with osc 64-120 rad/s; 11 arcs verified each of
    # the 13, and one hypothesis found, osc 118 rad/s, needs 15).  Such a case is feasible
    # all the same, so the STPM with more arcs must verify it: a SolverError with 21 arcs,
    # or any other exception, fails the test.
    for n_arcs in (None, 11, 15, 21):
        solver = stpm if n_arcs is None else stpm_with_arcs(n_arcs)
        try:
            res = solver.solve([x0, x1, x2, x3], x3_ref, d, target=target)
            break
        except SolverError:
            if n_arcs == 21:
                raise
    assert res.success and res.T >= 0  # T = 0 when the start is already on the target
    # independent re-simulation with the closed-form flow, arc by arc
    am = abstract_model(PARS)
    x = np.array([x0, x1, x2, x3])
    worst_x0 = abs(x0)
    for dt, u in zip(res.durations, res.controls):
        x = np.asarray(am.S(dt, x, d, u)).ravel()
        worst_x0 = max(worst_x0, abs(x[0]))
    x_ss = am.x_ss(x3_ref, d)
    err = np.abs(x - x_ss)
    if target == "band":
        assert np.all(err <= band_halfwidth(PARS) * (1 + 1e-6) + 1e-6)
    else:
        assert np.all(err[[0, 2, 3]] <= 1e-5 * np.array([A.x0_hat, A.r, A.x0_hat]))
    assert worst_x0 <= A.x0_hat * (1 + 1e-6)
