"""The adaptive Kalman filter (``KalmanConfig(adapt=True)``, ``ControllerConfig.adaptive()``)
and the LQR's hand-back on a new reference."""

import casadi as ca
import numpy as np
import pytest

from tscontrol import DrivePars, codegen
from tscontrol.sim.drive_loop import replay
from tscontrol.cases import generate_cases
from tscontrol.control import controller as ctl
from tscontrol.control.kalman import (
    ADAPT_LABELS, KalmanConfig, adaptive_initial_covariance, adaptive_predict_expressions, kalman_design,
)
from tscontrol.control.lqr import LQRConfig
from tscontrol.control.sqtoc import SQTOCConfig
from tscontrol.sim.scenarios import run_drive_step


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module")
def cases(pars):
    return generate_cases(pars, 3, 0)


def predict(pars, cfg, z, P, T_e):
    zs, Ps, Ts = ca.SX.sym("z", 8), ca.SX.sym("P", 8, 8), ca.SX.sym("T")
    f = ca.Function("f", [zs, Ps, Ts], list(adaptive_predict_expressions(pars, cfg, zs, Ps, Ts)))
    zn, Pn = f(z, P, T_e)
    return np.asarray(zn).ravel(), np.asarray(Pn)


@pytest.mark.parametrize("a", [(0.0, 0.0, 0.0), (0.25, -0.2, 0.15)])
def test_prediction_is_the_exact_discretisation_of_the_scaled_plant(pars, a):
    """``1 + a`` scales 1/J_m, 1/J_l and c: the RK4 step equals the exact ZOH of the linear
    filter built for ``J_m/(1+a_Jm)``, ``J_l/(1+a_Jl)``, ``c (1+a_c)`` (and the covariance
    the linear filter's ``Ad P Ad' + Q`` when a = 0)."""
    cfg = KalmanConfig(adapt=True)
    x = np.array([150.0, 0.4, 3.0, 140.0, -1.0])
    z = np.concatenate([x, a])
    P = adaptive_initial_covariance(pars, cfg)
    zn, Pn = predict(pars, cfg, z, P, 12.0)
    scaled = pars.replace(J_m=pars.J_m / (1 + a[0]), J_l=pars.J_l / (1 + a[1]), c=pars.c * (1 + a[2]))
    des = kalman_design(scaled, cfg)
    want = des.Ad @ x + des.Bd * 12.0
    want[1] = np.angle(np.exp(1j * want[1]))
    np.testing.assert_allclose(zn[:5], want, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(zn[5:], a)  # constants
    if not any(a):
        # known parameters (no parameter variance): the linear filter's covariance step
        d0 = kalman_design(pars, cfg)
        P0 = P.copy()
        P0[5:, 5:] = 0.0
        _, Pn0 = predict(pars, cfg, z, P0, 12.0)
        np.testing.assert_allclose(Pn0[:5, :5], d0.Ad @ P[:5, :5] @ d0.Ad.T + d0.Q, rtol=1e-9, atol=1e-14)
        # uncertain parameters add variance to the speed and the shaft torque
        assert Pn[0, 0] > Pn0[0, 0] and Pn[2, 2] > Pn0[2, 2]
        np.testing.assert_allclose(Pn[5:, 5:], P[5:, 5:], rtol=1e-9)


def test_memory_layout_and_initial_covariance(pars):
    cfg = ctl.ControllerConfig.adaptive()
    mem = ctl.initial_memory(pars, cfg, x_hat=np.zeros(5))
    assert ctl.MEM_LABELS[ctl.MEM_ADAPT:ctl.MEM_ADAPT + 3] == tuple(f"{n}_prior" for n in ADAPT_LABELS)
    Pa = ctl.MEM_LAYOUT.get(mem, "Pa_prior").reshape(3, 8)
    np.testing.assert_allclose(Pa[:, 5:], cfg.kalman.sigma_adapt**2 * np.eye(3))
    assert np.all(Pa[:, :5] == 0) and np.all(ctl.MEM_LAYOUT.get(mem, "a_prior") == 0)
    # the linear filter leaves the block at zero
    assert np.all(ctl.initial_memory(pars, x_hat=np.zeros(5))[ctl.MEM_ADAPT:] == 0)


def final_estimates(pars, case, plant_pars, cc):
    run = run_drive_step(pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, duration=0.04, plant_pars=plant_pars,
                         x_init=case.x_init, seed=case.index, controller_config=cc)
    return np.array([run[n][-1] for n in ADAPT_LABELS]), run


@pytest.mark.parametrize("key,fac,index", [("J_m", 0.8, 0), ("c", 1.2, 2)])
def test_the_filter_finds_an_inertia_or_stiffness_error_in_one_step(pars, cases, key, fac, index):
    """One reference step on a plant 20 % off: the matching estimate moves most of the way to
    the truth (1/0.8 - 1 = 0.25 for J_m, 0.2 for c), the other two stay near 0."""
    true = {"J_m": 1 / fac - 1, "c": fac - 1}[key]
    i = {"J_m": 0, "c": 2}[key]
    a, _ = final_estimates(pars, cases[1], pars.scaled(**{key: fac}), ctl.ControllerConfig.adaptive())
    assert 0.7 * true <= a[i] <= 1.3 * true, a
    assert np.all(np.abs(np.delete(a, i)) < 0.06), a


def test_the_nominal_plant_leaves_the_estimates_near_zero(pars, cases):
    for c in cases:
        a, run = final_estimates(pars, c, pars, ctl.ControllerConfig.adaptive())
        assert np.all(np.abs(a) < 0.03), a
        assert np.isfinite(run.metrics()["time_to_band"])


def test_a_new_reference_goes_back_to_the_time_optimal_law(pars):
    """With a hysteresis that never hands back (leave_fraction 1e6), a reference step still
    ends the LQR's hold: the controller clears the LQR flag when T_s_ref moves."""
    cc = ctl.ControllerConfig(sqtoc=SQTOCConfig(lqr=LQRConfig(leave_fraction=1e6)))
    run = run_drive_step(pars, -7.3, x3_from=2.0, t_pre=0.005, duration=0.02, controller_config=cc)
    k0 = int(np.flatnonzero(run.t >= 0)[0])
    assert np.all(run["lqr_active"][k0 - 20:k0] == 1)  # holding x3_from
    # the SQTOC takes over at once: the torque slews down towards -x0_hat
    assert np.all(run["lqr_active"][k0:k0 + 20] == 0)
    assert np.all(np.diff(run["T_e_ref"][k0:k0 + 14]) < 0) and run["T_e_ref"][k0 + 20] < -15
    assert run.metrics()["time_to_band"] < 0.01
    # a small move (within the band) keeps the LQR
    small = run_drive_step(pars, 2.1, x3_from=2.0, t_pre=0.005, duration=0.005, controller_config=cc)
    assert np.all(small["lqr_active"][np.flatnonzero(small.t >= -0.001)] == 1)


def test_adaptive_step_is_finite_for_wild_inputs(pars):
    f = ctl.controller_step_function(pars, ctl.ControllerConfig.adaptive())
    rng = np.random.default_rng(3)
    for _ in range(200):
        mem = rng.uniform(-1e9, 1e9, ctl.N_MEM) * (rng.uniform(size=ctl.N_MEM) < 0.5)
        duty, mem_next, diag = f(rng.uniform(-1e6, 1e6, 3), rng.uniform(-1e6, 1e6), rng.uniform(-1e6, 1e6),
                                 rng.uniform(-1e6, 1e6), float(rng.uniform() < 0.5), mem, -1, -1)
        d = np.asarray(duty).ravel()
        assert np.all((d >= 0) & (d <= 1))
        assert np.all(np.isfinite(np.asarray(mem_next))) and np.all(np.isfinite(np.asarray(diag)))
        lim = ctl.ControllerConfig.adaptive().kalman.adapt_limit
        for n in ADAPT_LABELS:  # the estimates stay clipped, every call
            assert abs(float(np.asarray(diag).ravel()[ctl.DIAG_LABELS.index(n)])) <= lim
            assert abs(float(np.asarray(mem_next).ravel()[ctl.MEM_LABELS.index(f"{n}_prior")])) <= lim + 1e-12


@pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler (apt install gcc)")
def test_generated_c_of_the_adaptive_controller_matches_python_in_closed_loop(pars, tmp_path):
    cc = ctl.ControllerConfig.adaptive()
    run = run_drive_step(pars, -7.3, duration=0.015, controller_config=cc, plant_pars=pars.scaled(J_m=0.8))
    X0 = run.X0
    plant = pars.scaled(J_m=0.8)
    py = replay(pars, ctl.controller_step_function(pars, cc), X0, run.U, plant_pars=plant)
    np.testing.assert_allclose(py["x"][:-1], run.Y[:, :6], rtol=1e-9, atol=1e-9)  # same loop as the scenario
    gen = codegen.generate_controller(pars, tmp_path, controller_config=cc)
    cf = codegen.CFunction(codegen.compile_shared(gen), gen.functions["controller_step"])
    c = replay(pars, cf, X0, run.U, plant_pars=plant)
    np.testing.assert_array_equal(c["duty"], py["duty"])
    assert np.any(np.abs(py["diag"][:, ctl.DIAG_LABELS.index("a_Jm")]) > 0.05)  # the adaptive part is exercised
