"""The Kalman filter of the mechanics (Fig. 1): omega_m, theta_m, T_s, omega_l, T_l."""

import numpy as np
import pytest
import scipy.linalg

from tscontrol.control.kalman import KalmanConfig, kalman_design, kalman_function, mechanics_matrices
from tscontrol.control.ptc import ptc_function
from tscontrol.sim.plants import DrivePlant, PlantConfig


def test_discrete_model_is_the_exact_zoh_of_the_mechanics(pars):
    des = kalman_design(pars, KalmanConfig())
    A, B = mechanics_matrices(pars)
    assert np.allclose(des.Ad, scipy.linalg.expm(A * pars.h), atol=1e-12)
    # T_s' = c/p (omega_m - omega_l) and the other rows of eq. (1)
    assert A[2, 0] == pytest.approx(pars.c / pars.p) and A[0, 2] == pytest.approx(-pars.p / pars.J_m)
    q = 2 * np.pi * pars.p / 4096
    assert des.R == pytest.approx(q**2 / 12)


@pytest.fixture(scope="module")
def noisy_run(pars):
    """A drive run under exact-state PTC with a torque profile and a load step; what a rig measures."""
    rng = np.random.default_rng(7)
    plant = DrivePlant(pars, PlantConfig("avg"))
    ptc = ptc_function(pars)
    N = 4000
    T_ref = np.where(np.arange(N) < 1000, 6.0, np.where(np.arange(N) < 2500, -4.0, 2.0))
    T_l = np.where(np.arange(N) < 2000, 0.0, 2.5)
    x = np.zeros(6)
    duty = np.full(3, 0.5)
    xs, meas_i, meas_th = [], [], []
    for k in range(N):
        i_abc, th = plant.measure(x, rng.normal(0, 0.05, 3), plant.pp)
        xs.append(x)
        meas_i.append(np.asarray(i_abc).ravel())
        meas_th.append(float(th))
        r = ptc(i_dq=x[:2], omega_m=x[2], theta_m=x[3], duty_prev=duty, T_e_ref=T_ref[k], v_dc=560.0)
        x = np.asarray(plant.step(x, duty, 560.0, T_l[k], plant.pp)[0]).ravel()
        duty = np.asarray(r["duty"]).ravel()
    return np.array(xs), np.array(meas_i), np.array(meas_th), T_l


def test_filter_converges_on_a_noisy_run(pars, noisy_run):
    """From a wrong start (50 rad/s, 0.5 rad, 3 Nm, 2 Nm off) the estimates converge; the
    torque input is computed from the noisy measured currents, the angle is quantised."""
    xs, meas_i, meas_th, T_l = noisy_run
    kf = kalman_function(pars)
    des = kalman_design(pars, KalmanConfig())
    z = np.array([50.0, 0.5, 3.0, 0.0, -2.0])
    P = np.diag([100.0, 1.0, 6.0, 100.0, 4.0]) ** 2  # the prior says: don't know
    est = []
    for k in range(len(xs)):
        theta_meas = pars.p * (meas_th[k] + np.pi / 4096)
        i_a, i_b, i_c = meas_i[k]
        i_al, i_be = (2 * i_a - i_b - i_c) / 3, (i_b - i_c) / np.sqrt(3)
        # update first (angle for the Park transform), torque from the measured currents
        x_upd = np.asarray(kf(z, P, theta_meas, 0.0)[0]).ravel()
        c, s = np.cos(x_upd[1]), np.sin(x_upd[1])
        i_d, i_q = c * i_al + s * i_be, -s * i_al + c * i_be
        T_e = 1.5 * pars.p * (pars.psi_m * i_q + (pars.L_d - pars.L_q) * i_d * i_q)
        x_upd, z, P, _ = kf(z, P, theta_meas, T_e)
        est.append(np.asarray(x_upd).ravel())
        z, P = np.asarray(z).ravel(), np.asarray(P)
    est = np.array(est)
    true = np.column_stack([xs[:, 2], xs[:, 3], xs[:, 4], xs[:, 5], T_l])
    err = est - true
    err[:, 1] = np.angle(np.exp(1j * err[:, 1]))
    assert abs(err[0, 0]) > 10  # it really started wrong
    late = slice(1500, 2000)  # converged, before the load step
    assert np.abs(err[late, 0]).max() < 3.0  # omega_m [rad/s el.]
    assert np.abs(err[late, 1]).max() < 0.01  # theta_m [rad el.]
    assert np.abs(err[late, 2]).max() < 0.3  # T_s [Nm]
    assert np.abs(err[late, 4]).max() < 0.3  # T_l [Nm]
    # after the unknown load step of 2.5 Nm, the load estimate follows
    assert np.abs(err[3500:, 4]).max() < 0.3
    assert np.abs(err[3500:, 2]).max() < 0.3
    # the covariance converged to the DARE solution
    assert np.allclose(P, des.P_ss, rtol=1e-4, atol=1e-10)


def test_angle_is_wrapped_and_innovation_too(pars):
    kf = kalman_function(pars)
    des = kalman_design(pars, KalmanConfig())
    z = np.array([0.0, np.pi - 0.001, 0.0, 0.0, 0.0])
    x_upd, x_next, _, innov = kf(z, des.P_ss, -np.pi + 0.001, 0.0)
    assert float(innov) == pytest.approx(0.002, abs=1e-9)
    assert -np.pi <= float(np.asarray(x_upd).ravel()[1]) <= np.pi
