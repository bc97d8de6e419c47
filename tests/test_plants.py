"""The drive plant simulator: eqs. (1)-(5), average and switched PWM inverter models."""

import casadi as ca
import numpy as np
import pytest

from tscontrol.models import drive_model, inverter_model
from tscontrol.sim.plants import DrivePlant, PlantConfig, pwm_segments


@pytest.fixture(scope="module")
def plants(pars):
    return DrivePlant(pars, PlantConfig("avg", substeps=1)), DrivePlant(pars, PlantConfig("pwm", substeps=1))


def test_average_plant_matches_the_alpha_beta_model_of_eq1(pars):
    """One period with the eq. (5) voltage, against cvodes on the foundation's f_ab."""
    plant = DrivePlant(pars, PlantConfig("avg", substeps=2))
    dm = drive_model(pars)
    duty = np.array([0.8, 0.35, 0.2])
    v_ab = np.asarray(inverter_model().voltage(duty, 560.0)).ravel()
    x = ca.SX.sym("x", 6)
    F = ca.integrator("F", "cvodes", {"x": x, "ode": dm.f_ab(x, v_ab, 1.5)}, 0.0, pars.h,
                      {"abstol": 1e-12, "reltol": 1e-12})
    x_dq0 = np.array([2.0, 9.0, 250.0, 0.7, 3.0, 240.0])
    c, s = np.cos(x_dq0[3]), np.sin(x_dq0[3])
    x_ab0 = np.concatenate([[c * 2.0 - s * 9.0, s * 2.0 + c * 9.0], x_dq0[2:]])
    ref = np.asarray(dm.state_ab_to_dq(F(x0=x_ab0)["xf"])).ravel()
    got = np.asarray(plant.step(x_dq0, duty, 560.0, 1.5, plant.pp)[0]).ravel()
    assert np.allclose(got, ref, rtol=1e-7, atol=1e-7)
    assert abs(got[1] - x_dq0[1]) > 0.2  # the current really moved


def test_pwm_segments_reproduce_the_duty_cycles_and_the_period(pars):
    d = ca.SX.sym("d", 3)
    segs = pwm_segments(d, pars.h)
    f = ca.Function("f", [d], [sum(t for t, _ in segs), sum(t * s for t, s in segs)])
    rng = np.random.default_rng(1)
    for duty in list(rng.uniform(0, 1, (50, 3))) + [np.array([0.5, 0.5, 0.2]), np.array([1.0, 0.0, 1.0])]:
        total, on = f(duty)
        assert float(total) == pytest.approx(pars.h, rel=1e-12)
        assert np.allclose(np.asarray(on).ravel(), duty * pars.h, rtol=0, atol=1e-15)


def test_average_and_switched_plants_agree(plants, rng):
    """Stated tolerance: from the same state, over one period with duty cycles anywhere in
    [0.05, 0.95], the samples at the zero-vector centre agree within 1e-4 A and the period-mean
    currents within 1e-3 A (the ripple of symmetric PWM averages out); the mechanics within 1e-4 (rad/s, Nm)."""
    avg, pwm = plants
    for _ in range(200):
        x = np.array([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-400, 400),
                      rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-400, 400)])
        duty = rng.uniform(0.05, 0.95, 3)
        xa, ia, _ = avg.step(x, duty, 560.0, 2.0, avg.pp)
        xp, ip, peak = pwm.step(x, duty, 560.0, 2.0, pwm.pp)
        xa, xp = np.asarray(xa).ravel(), np.asarray(xp).ravel()
        assert np.abs(xa[:2] - xp[:2]).max() < 1e-4
        assert np.abs(np.asarray(ia) - np.asarray(ip)).max() < 1e-3
        assert np.allclose(xa[2:], xp[2:], rtol=1e-7, atol=1e-4)
        assert float(peak) >= np.hypot(*xp[:2]) - 1e-12


def test_encoder_quantisation_and_phase_currents(pars):
    plant = DrivePlant(pars, PlantConfig("avg", encoder_lines=4096))
    q = 2 * np.pi / 4096
    for theta_e in (0.0, 0.123, 5.0, -2.0, 40.0):
        x = np.array([1.0, 2.0, 0.0, theta_e, 0.0, 0.0])
        i_abc, th = plant.measure(x, [0.1, 0.0, -0.1], plant.pp)
        mech = (theta_e / pars.p) % (2 * np.pi)
        assert float(th) == pytest.approx(np.floor(mech / q) * q, abs=1e-12)
        assert 0.0 <= float(th) < 2 * np.pi
        i_abc = np.asarray(i_abc).ravel() - [0.1, 0.0, -0.1]
        assert i_abc.sum() == pytest.approx(0.0, abs=1e-12)
        c, s = np.cos(theta_e), np.sin(theta_e)
        assert i_abc[0] == pytest.approx(c * 1.0 - s * 2.0)


def test_plant_parameters_are_an_input(pars):
    """One compiled plant serves any plant parameter set (model-mismatch studies)."""
    plant = DrivePlant(pars)
    other = DrivePlant(pars.scaled(J_m=1.3, L_q=0.8))
    assert plant.step is other.step
    x = np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0])
    a = np.asarray(plant.step(x, [0.5] * 3, 560.0, 0.0, plant.pp)[0]).ravel()
    b = np.asarray(plant.step(x, [0.5] * 3, 560.0, 0.0, other.pp)[0]).ravel()
    assert b[2] < a[2]  # the heavier motor accelerates less
    assert not np.allclose(a[:2], b[:2])  # and the smaller L_q moves the current more


def test_shaft_damping_dissipates_the_oscillation(pars):
    """b_s (not in the paper) enters the transmitted torque: the shaft oscillation decays faster."""
    plant = DrivePlant(pars)
    amp = {}
    for b_s in (0.0, 0.05):
        pp = DrivePlant(pars.replace(b_s=b_s)).pp
        x = np.array([0.0, 0.0, 0.0, 0.0, 3.0, 0.0])  # twisted shaft, currents off
        T_s = []
        for _ in range(2000):
            x = np.asarray(plant.step(x, [0.5] * 3, 560.0, 0.0, pp)[0]).ravel()
            T_s.append(x[4])
        amp[b_s] = np.abs(T_s[-300:]).max()
    # the zero vector short-circuits the windings, so the undamped shaft loses energy too
    # (back-EMF currents); the shaft damping takes much more
    assert amp[0.05] < 0.5 * amp[0.0]
