import casadi as ca
import numpy as np
import pytest

from tscontrol.models import abstract_model, drive_model
from tscontrol.models.abstract import zoh


@pytest.fixture(scope="module")
def am(pars):
    return abstract_model(pars)


def cvodes_flow(f, x0, u, d, t):
    """Reference: CasADi's cvodes on f(x, u, d) with tight tolerances."""
    x = ca.SX.sym("x", 4)
    F = ca.integrator("F", "cvodes", {"x": x, "ode": f(x, u, d)}, 0.0, t, {"abstol": 1e-13, "reltol": 1e-13})
    return np.asarray(F(x0=x0)["xf"]).ravel()


def consistent_state(pars, rng):
    a = pars.abstract
    T_e = rng.uniform(-a.x0_hat, a.x0_hat)
    T_s = rng.uniform(-8, 8)
    dw = rng.uniform(-100, 100)
    return np.array([T_e, a.k1 * (T_e - a.sigma * T_s), dw, T_s])


@pytest.mark.parametrize("t", [1e-4, 3e-3, 0.02])
def test_step_response_S_matches_cvodes(am, pars, rng, t):
    for _ in range(3):
        x0 = consistent_state(pars, rng)
        u = rng.choice([-1, 0, 1]) * pars.abstract.u_hat
        d = rng.uniform(-3, 3)
        ref = cvodes_flow(am.f, x0, u, d, t)
        got = np.asarray(am.S(t, x0, d, u)).ravel()
        scale = np.maximum(np.abs(ref), 1.0)
        assert np.max(np.abs(got - ref) / scale) < 1e-9


def test_S_off_invariant_manifold_and_backward(am, pars):
    x0 = np.array([1.0, 5.0, -3.0, 2.0])  # x1 != k1 (x0 - sigma x3)
    ref = cvodes_flow(am.f, x0, 100.0, 1.0, 2e-3)
    assert np.allclose(np.asarray(am.S(2e-3, x0, 1.0, 100.0)).ravel(), ref, rtol=1e-9, atol=1e-9)
    back = np.asarray(am.S(-2e-3, ref, 1.0, 100.0)).ravel()
    assert np.allclose(back, x0, atol=1e-9)


def test_zoh_step_is_S_at_h(am, pars, rng):
    x0 = consistent_state(pars, rng)
    u, d = 123.0, -2.0
    assert np.allclose(np.asarray(am.step(x0, u, d)), np.asarray(am.S(pars.h, x0, d, u)), rtol=1e-12, atol=1e-10)
    Ad, Bd, Ed = am.discretise(2 * pars.h)
    two = am.step(am.step(x0, u, d), u, d)
    assert np.allclose(Ad @ x0 + Bd * u + Ed * d, np.asarray(two).ravel(), rtol=1e-12, atol=1e-10)


def test_zoh_double_integrator_closed_form():
    Ad, Bd = zoh(np.array([[0, 1], [0, 0]]), np.array([0, 1]), 0.5)
    assert np.allclose(Ad, [[1, 0.5], [0, 1]]) and np.allclose(Bd.ravel(), [0.125, 0.5])


def test_invariant_is_conserved(am, pars):
    a = pars.abstract
    inv = np.array([-a.k1, 1.0, 0.0, a.k1 * a.sigma])  # x1 - k1 (x0 - sigma x3)
    assert np.allclose(inv @ am.A, 0.0) and abs(inv @ am.B) < 1e-9 and abs(inv @ am.E) < 1e-12


@pytest.mark.parametrize("x3_ref, d", [(-7.3, 0.0), (5.0, 2.5), (0.0, -3.0)])
def test_steady_state_is_equilibrium(am, x3_ref, d):
    xss = am.x_ss(x3_ref, d)
    assert np.allclose(np.asarray(am.f(xss, 0.0, d)).ravel(), 0.0, atol=1e-12)
    assert xss[3] == x3_ref and xss[2] == 0.0


def test_steady_state_eq15(am, pars):
    """T_e^ss = (1 + J_m/J_l) T_s* - J_m/J_l T_l, eq. (15)."""
    xss = am.x_ss(4.0, 1.5)
    assert xss[0] == pytest.approx((1 + pars.J_m / pars.J_l) * 4.0 - pars.J_m / pars.J_l * 1.5)


def test_steady_state_is_stationary_for_the_drive(pars):
    """With T_e = T_e_ss the drive's abstract state does not move (both speeds ramp alike)."""
    dm = drive_model(pars)
    am = abstract_model(pars)
    x3_ref, d, w = 3.0, 1.0, 200.0
    xss = am.x_ss(x3_ref, d)
    # dq currents giving T_e_ss on the MTPA curve
    from tscontrol.params import mtpa_currents_for_torque

    i_d, i_q = mtpa_currents_for_torque(pars, xss[0])
    v_d = pars.r_s * i_d - w * pars.L_q * i_q
    v_q = pars.r_s * i_q + w * (pars.L_d * i_d + pars.psi_m)
    x = np.array([i_d, i_q, w, 0.3, x3_ref, w])
    xdot = np.asarray(dm.f_dq(x, [v_d, v_q], d)).ravel()
    assert np.allclose(xdot[:2], 0.0, atol=1e-9)
    T_e = float(dm.torque([i_d, i_q]))
    assert T_e == pytest.approx(xss[0], rel=1e-9)
    # d/dt of the abstract state of eq. (9): T_e, k1 (T_e - sigma T_s), omega_m - omega_l, T_s
    dx_abs = np.array([0.0, pars.abstract.k1 * (0.0 - pars.abstract.sigma * xdot[4]), xdot[2] - xdot[5], xdot[4]])
    assert np.allclose(dx_abs, 0.0, atol=1e-9)
    assert xdot[2] == pytest.approx(xdot[5]) and xdot[2] != 0.0


def test_change_of_variables_round_trip(am, rng):
    for _ in range(5):
        T_e, w_m, T_s, w_l = rng.normal(size=4) * [5, 100, 5, 100]
        x = am.to_abstract(T_e, w_m, T_s, w_l)
        back = [float(v) for v in am.from_abstract(x, w_l)]
        assert np.allclose(back, [T_e, w_m, T_s])


def test_abstract_model_matches_drive_mechanics(am, pars, rng):
    """Eq. (11) is the drive's mechanics in the coordinates of eq. (9), with dT_e/dt = u/tau0."""
    dm = drive_model(pars)
    for _ in range(3):
        x = np.array([0.0, rng.uniform(-10, 10), rng.uniform(-300, 300), 0.0, rng.uniform(-5, 5), rng.uniform(-300, 300)])
        d = rng.uniform(-3, 3)
        xdot = np.asarray(dm.f_dq(x, [0.0, 0.0], d)).ravel()
        T_e = float(dm.torque(x[:2]))
        z = np.asarray(am.to_abstract(T_e, x[2], x[4], x[5])).ravel()
        zdot = np.asarray(am.f(z, 0.0, d)).ravel()
        a = pars.abstract
        assert zdot[2] == pytest.approx(xdot[2] - xdot[5], rel=1e-9, abs=1e-9)
        assert zdot[3] == pytest.approx(xdot[4], rel=1e-9, abs=1e-9)
        assert zdot[1] == pytest.approx(-a.k1 * a.sigma * xdot[4], rel=1e-9, abs=1e-9)


def test_circle_centres_eq20(am, pars):
    a = pars.abstract
    c1, c2 = am.centre(a.u_hat, 2.0)
    assert float(c1) == pytest.approx(-a.k_d / a.omega_c * 2.0)
    assert float(c2) == pytest.approx(a.r)
    # trajectories with constant u are circles about that centre
    x0 = np.array([0.0, 10.0, -20.0, 0.0])
    for t in np.linspace(0, 0.02, 7):
        x = np.asarray(am.S(t, x0, 2.0, a.u_hat)).ravel()
        r0 = np.hypot(x0[1] - float(c1), x0[2] - float(c2))
        assert np.hypot(x[1] - float(c1), x[2] - float(c2)) == pytest.approx(r0)
