import casadi as ca
import numpy as np
import pytest

from tscontrol.models import drive_model, inverter_model
from tscontrol.models.inverter import SWITCH_STATES, active_states, basic_vectors


def test_dq_and_alpha_beta_models_agree_along_a_trajectory(pars):
    dm = drive_model(pars)
    x = ca.SX.sym("x", 6)
    v_ab = ca.DM([150.0, -80.0])
    T_l = 1.0
    opts = {"abstol": 1e-12, "reltol": 1e-12}
    F_ab = ca.integrator("F_ab", "cvodes", {"x": x, "ode": dm.f_ab(x, v_ab, T_l)}, 0.0, 4e-3, opts)
    f_dq = dm.f_dq(x, dm.ab_to_dq(v_ab, x[3]), T_l)  # same stationary voltage seen from the rotor
    F_dq = ca.integrator("F_dq", "cvodes", {"x": x, "ode": f_dq}, 0.0, 4e-3, opts)
    x_ab0 = np.array([2.0, -1.0, 150.0, 0.4, 1.0, 140.0])
    x_dq0 = np.asarray(dm.state_ab_to_dq(x_ab0)).ravel()
    x_ab = np.asarray(F_ab(x0=x_ab0)["xf"]).ravel()
    x_dq = np.asarray(F_dq(x0=x_dq0)["xf"]).ravel()
    assert np.allclose(np.asarray(dm.state_ab_to_dq(x_ab)).ravel(), x_dq, rtol=1e-8, atol=1e-8)
    assert abs(x_dq[1] - x_dq0[1]) > 1.0  # the trajectory actually moved


def test_saliency_inductance(pars):
    dm = drive_model(pars)
    L0 = np.asarray(dm.L_s(0.0))
    assert np.allclose(L0, np.diag([pars.L_d, pars.L_q]))
    L90 = np.asarray(dm.L_s(np.pi / 2))
    assert np.allclose(L90, np.diag([pars.L_q, pars.L_d]))


def test_torque_eq2(pars):
    dm = drive_model(pars)
    i_d, i_q = -2.0, 7.0
    assert float(dm.torque([i_d, i_q])) == pytest.approx(1.5 * 3 * (0.226 * 7.0 + (8.4e-3 - 11.1e-3) * -2.0 * 7.0))


def test_eq6_under_the_papers_simplifications(pars):
    """No resistance, no back-EMF (omega_m = 0), no reluctance torque (L_d = L_q): dT_e/dt = 3 p psi_m/(2 L_q) v_q."""
    p0 = pars.replace(r_s=0.0, L_d=pars.L_q)
    dm = drive_model(p0)
    x = ca.SX.sym("x", 6)
    v = ca.SX.sym("v", 2)
    dTe = ca.jtimes(dm.torque(x[:2]), x, dm.f_dq(x, v, 0.0))
    f = ca.Function("dTe", [x, v], [dTe])
    for v_dq in ([0.0, 100.0], [50.0, -200.0]):
        xv = [3.0, 5.0, 0.0, 0.7, 1.0, 0.0]
        assert float(f(xv, v_dq)) == pytest.approx(3 * p0.p * p0.psi_m / (2 * p0.L_q) * v_dq[1])
    # and with the full model the extra terms are really there
    dm_full = drive_model(pars)
    dTe_full = ca.Function("g", [x, v], [ca.jtimes(dm_full.torque(x[:2]), x, dm_full.f_dq(x, v, 0.0))])
    assert float(dTe_full([3.0, 5.0, 300.0, 0.7, 1.0, 0.0], [0.0, 100.0])) != pytest.approx(
        3 * pars.p * pars.psi_m / (2 * pars.L_q) * 100.0, rel=1e-3
    )


def test_inverter_eq5_vectors_and_hexagon():
    inv = inverter_model()
    v_dc = 560.0
    vecs = basic_vectors(v_dc)
    assert vecs.shape == (7, 2)
    for k, s in enumerate(active_states()):
        assert np.allclose(np.asarray(inv.voltage(s, v_dc)).ravel(), vecs[k + 1])
    for s in SWITCH_STATES:
        v = np.asarray(inv.voltage(s, v_dc)).ravel()
        assert float(inv.hexagon_margin(v, v_dc)) >= -1e-9
        assert np.linalg.norm(v) <= 2 / 3 * v_dc + 1e-9
    assert np.allclose(np.asarray(inv.voltage([1, 1, 1], v_dc)).ravel(), 0.0)
    # inner radius v_dc/sqrt(3): inside, on, outside
    for ang in np.linspace(0, 2 * np.pi, 13):
        e = np.array([np.cos(ang), np.sin(ang)])
        assert float(inv.hexagon_margin(0.99 * v_dc / np.sqrt(3) * e, v_dc)) > 0
    assert float(inv.hexagon_margin([2 / 3 * v_dc * 1.01, 0.0], v_dc)) < 0
    assert float(inv.hexagon_margin([2 / 3 * v_dc * 0.99, 0.0], v_dc)) > 0


def test_svm_duty_inverts_eq5_inside_hexagon(rng):
    inv = inverter_model()
    v_dc = 560.0
    for _ in range(50):
        d = rng.uniform(0, 1, 3)
        v = np.asarray(inv.voltage(d, v_dc)).ravel()
        dd = np.asarray(inv.duty(v, v_dc)).ravel()
        assert np.all((dd >= 0) & (dd <= 1))
        assert np.allclose(np.asarray(inv.voltage(dd, v_dc)).ravel(), v, atol=1e-9)
        assert np.isclose(dd.max() + dd.min(), 1.0)  # centred: equal zero-vector halves
