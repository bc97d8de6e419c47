"""The whole controller of one period (``controller_step``) and the ``Controller`` object.

A linear stand-in replaces the SQTOC here (this file only), so these tests pin the cascade
around the outer law: Kalman filter, PTC, speed PI, memory, limits.
"""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tscontrol.control.controller import (
    DIAG_LABELS, MEM_LABELS, MEM_LAYOUT, N_MEM, Controller, ControllerConfig, controller_step_function, initial_memory,
    planning_pars,
)
from tscontrol.sim.drive_loop import DriveLoop, Y_LABELS
from tscontrol.sim.plants import DrivePlant, PlantConfig


def standin_outer(pars, k3=2.0, zeta=0.5):
    """Stand-in outer law (not the SQTOC): steady-state torque eq. (15) + stiffness + damping."""
    a = pars.abstract
    K2 = 2 * zeta * a.omega_c * pars.J_m / pars.p
    x, d, r, lp, om = (ca.SX.sym(n, m) for n, m in (("x", 4), ("d", 1), ("x3_ref", 1), ("lqr_prev", 1), ("omega_m", 1)))
    T = a.sigma * r - (a.sigma - 1) * d + k3 * (r - x[3]) - K2 * x[2]
    T = ca.fmin(ca.fmax(T, -a.x0_hat), a.x0_hat)
    return ca.Function("standin", [x, d, r, lp, om], [T, 0, ca.fabs(r - x[3]) < 0.1],
                       ["x", "d", "x3_ref", "lqr_prev", "omega_m"], ["T_e_ref", "mode", "lqr_active"])


@pytest.fixture(scope="module")
def cfg(pars):
    return ControllerConfig()


@pytest.fixture(scope="module")
def outer(pars):
    return standin_outer(pars)


@pytest.fixture(scope="module")
def fstep(pars, cfg, outer):
    return controller_step_function(pars, cfg, outer)


def test_signature(fstep):
    assert fstep.name() == "controller_step"
    assert fstep.name_in() == ["i_abc", "theta_enc", "v_dc", "ref", "mode", "mem", "tick", "sample_seq"]
    assert fstep.name_out() == ["duty", "mem_next", "diag"]
    assert fstep.size1_in(5) == N_MEM == len(MEM_LABELS)
    assert fstep.size1_out(2) == len(DIAG_LABELS)
    # MX of SX stages with conditionals: only the branch that applies is evaluated
    assert fstep.is_a("MXFunction")


big = st.floats(-1e12, 1e12, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(i_abc=st.lists(big, min_size=3, max_size=3), theta=big, v_dc=big, ref=big,
       mode=st.sampled_from([0.0, 1.0, -3.0, 7.0]), mem=st.lists(big, min_size=N_MEM, max_size=N_MEM))
def test_duty_in_unit_interval_and_outputs_finite_for_any_finite_input(fstep, i_abc, theta, v_dc, ref, mode, mem):
    duty, mem_next, diag = fstep(i_abc, theta, v_dc, ref, mode, mem, -1, -1)
    d = np.asarray(duty).ravel()
    assert np.all(d >= 0) and np.all(d <= 1)
    assert np.all(np.isfinite(np.asarray(mem_next))) and np.all(np.isfinite(np.asarray(diag)))


def test_controller_object_matches_the_function_and_resets(pars, cfg, outer, fstep):
    c = Controller(pars, cfg, outer=outer)
    mem0 = c.mem.copy()
    d1 = c.step([1.0, -0.5, -0.5], 0.3, 560.0, -2.0)
    duty, mem, diag = fstep([1.0, -0.5, -0.5], 0.3, 560.0, -2.0, 0, mem0, 0, 0)
    assert np.allclose(d1, np.asarray(duty).ravel())
    assert np.allclose(c.mem, np.asarray(mem).ravel())
    assert set(c.diag) == set(DIAG_LABELS)
    c.step([1.0, -0.5], 0.3, 560.0, -2.0)  # accepts two phases: i_c = -i_a - i_b
    c.reset()
    assert np.allclose(c.mem, mem0)
    assert np.allclose(c.step([1.0, -0.5, -0.5], 0.3, 560.0, -2.0), d1)
    with pytest.raises(ValueError):  # (NaN is data, not an error: tests/test_safety.py)
        c.step([1.0, 0, 0, 0], 0.0, 560.0, 0.0)


def test_initial_memory_from_the_encoder(pars, cfg):
    mem = initial_memory(pars, cfg, theta_enc=0.5)
    assert mem[MEM_LABELS.index("theta_m_prior")] == pytest.approx(np.angle(np.exp(1j * pars.p * (0.5 + np.pi / 4096))))
    assert np.allclose(MEM_LAYOUT.get(mem, "duty_loaded"), 0.5)


def test_controller_object_drives_a_hand_written_plant_loop(pars, cfg, outer):
    """The documented use: the object in a loop around a plant that is not the compiled loop."""
    plant = DrivePlant(pars, PlantConfig("avg"))
    ctrl = Controller(pars, cfg, mode="torque", outer=outer)
    x = np.zeros(6)
    duty_loaded = np.full(3, 0.5)
    rng = np.random.default_rng(3)
    T_s = []
    for k in range(600):
        i_abc, theta_enc = plant.measure(x, rng.normal(0, 0.05, 3), plant.pp)
        duty_next = ctrl.step(np.asarray(i_abc).ravel(), float(theta_enc), 560.0, -3.0)
        x = np.asarray(plant.step(x, duty_loaded, 560.0, 0.0, plant.pp)[0]).ravel()
        duty_loaded = duty_next
        T_s.append(x[4])
    assert abs(np.mean(T_s[-100:]) + 3.0) < 0.2
    assert abs(ctrl.diag["T_s_hat"] - x[4]) < 0.3


def test_compiled_loop_equals_the_object_loop(pars, cfg, outer):
    """The compiled closed loop (one CasADi step over plant + controller) and the Python loop
    with the object give the same trajectory."""
    loop = DriveLoop(pars, "drive-avg", cfg, chunk=64, outer=outer)
    N = 150
    U = np.zeros((N, 7))
    U[:, 1] = 560.0
    U[:, 5] = -3.0
    U[:, 2:5] = np.random.default_rng(4).normal(0, 0.05, (N, 3))
    x0 = np.zeros(6)
    _, Y = loop.run(loop.initial_state(x0), U)
    plant = DrivePlant(pars, PlantConfig("avg"))
    ctrl = Controller(pars, cfg, outer=outer)
    ctrl.reset(x_hat=np.zeros(5))
    x, duty_loaded = x0.copy(), np.full(3, 0.5)
    for k in range(N):
        i_abc, th = plant.measure(x, U[k, 2:5], plant.pp)
        assert np.allclose(Y[k, :6], x, atol=1e-9)
        duty_next = ctrl.step(np.asarray(i_abc).ravel(), float(th), 560.0, -3.0)
        x = np.asarray(plant.step(x, duty_loaded, 560.0, 0.0, plant.pp)[0]).ravel()
        duty_loaded = duty_next
    assert np.allclose(Y[-1, Y_LABELS.index("T_e_ref")], ctrl.diag["T_e_ref"])


def test_speed_mode_uses_the_pi(pars, cfg, fstep):
    mem = initial_memory(pars, cfg, x_hat=np.zeros(5))
    _, _, diag = fstep([0, 0, 0], 0.0, 560.0, 300.0, 1, mem, -1, -1)
    diag = dict(zip(DIAG_LABELS, np.asarray(diag).ravel()))
    a = planning_pars(pars, cfg).abstract  # x0_hat of 0.98 I_max
    hi = (0.98 * a.x0_hat + (a.sigma - 1) * diag["T_l_hat"]) / a.sigma
    assert diag["T_s_ref"] == pytest.approx(hi)  # saturated at the reachable limit for the estimated load
    assert diag["pi_saturated"] == 1.0


def test_over_current_and_dc_link_trips_latch_the_zero_vector(pars, cfg, fstep):
    """Protection: a measured over-current (or a dc link out of range) latches a fault; the
    duty cycles are then the zero vector (active short circuit) until the memory is reset."""
    mem = initial_memory(pars, cfg, x_hat=np.zeros(5))
    i_fault = [1.35 * pars.I_max, -0.6 * pars.I_max, -0.75 * pars.I_max]
    duty, mem, diag = fstep(i_fault, 0.0, 560.0, -7.3, 0, mem, -1, -1)
    i_fault_diag = dict(zip(DIAG_LABELS, np.asarray(diag).ravel()))["fault"]
    assert i_fault_diag == 1.0 and np.allclose(np.asarray(duty).ravel(), 0.5)
    duty, mem, diag = fstep([0.0, 0.0, 0.0], 0.0, 560.0, -7.3, 0, mem, -1, -1)  # normal again: still latched
    assert np.allclose(np.asarray(duty).ravel(), 0.5)
    for v_dc in (200.0, 800.0):
        _, _, diag = fstep([0.0, 0.0, 0.0], 0.0, v_dc, -7.3, 0, initial_memory(pars, cfg, x_hat=np.zeros(5)), -1, -1)
        assert dict(zip(DIAG_LABELS, np.asarray(diag).ravel()))["fault"] == 1.0
    duty, _, diag = fstep([0.0, 0.0, 0.0], 0.0, 560.0, -7.3, 0, initial_memory(pars, cfg, x_hat=np.zeros(5)), -1, -1)
    assert dict(zip(DIAG_LABELS, np.asarray(diag).ravel()))["fault"] == 0.0
    assert not np.allclose(np.asarray(duty).ravel(), 0.5)  # healthy: it modulates


def test_configs_are_plain_data_and_cache_by_value(pars, outer):
    """Equal configs share one step Function (lru_cache on (pars, cfg)); an outer law is an
    argument, never part of the config, and is not cached."""
    import dataclasses

    from tscontrol.control.sqtoc import SQTOCConfig

    assert isinstance(ControllerConfig().sqtoc, SQTOCConfig)
    assert "outer" not in {f.name for f in dataclasses.fields(ControllerConfig)}
    assert hash(ControllerConfig.adaptive()) == hash(ControllerConfig.adaptive())
    f1 = controller_step_function(pars, ControllerConfig.robust())
    assert controller_step_function(pars, ControllerConfig.robust()) is f1
    assert controller_step_function(pars, ControllerConfig()) is not f1
    g = controller_step_function(pars, ControllerConfig(), outer)
    assert g is not controller_step_function(pars, ControllerConfig())
    x = [1.0, -0.5, -0.5], 0.1, 560.0, -3.0, 0, initial_memory(pars, x_hat=np.zeros(5)), -1, -1
    assert float(g(*x)[2][DIAG_LABELS.index("T_e_ref")]) != float(controller_step_function(pars)(*x)[2][
        DIAG_LABELS.index("T_e_ref")])
