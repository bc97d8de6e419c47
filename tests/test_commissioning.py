"""Commissioning identification (tscontrol.control.identify, tscontrol.sim.commissioning)."""

import math

import numpy as np
import pytest

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.control.identify import (
    ElectricalFit, corrected_mechanics, electrical_least_squares, identified_pars,
)
from tscontrol.errors import InputError, UnreachableReferenceError
from tscontrol.optimal import AbstractSTPM
from tscontrol.sim.commissioning import (
    CommissioningConfig, commission, current_gain_for_noise, encoder_lines_from_log,
)
from tscontrol.sim.plants import PlantConfig
from tscontrol.sim.scenarios import run_drive_step
from tscontrol.targets import band_halfwidth


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module")
def plant(pars):
    """A drive off in every parameter the robustness benchmark varies, and in r_s and L_d."""
    return pars.scaled(J_m=0.8, J_l=1.15, c=1.2, L_q=1.2, L_d=0.85, r_s=1.3, psi_m=0.9)


@pytest.fixture(scope="module")
def result(pars, plant):
    return commission(pars, plant)


def test_commissioning_finds_every_parameter(result, plant):
    err = result.errors(plant)
    for name in ("J_m", "J_l", "c", "L_q", "r_s", "psi_m"):
        assert abs(err[name]) < 0.01, (name, err)
    assert abs(err["L_d"]) < 0.03, err  # the d axis is excited only by the MTPA current
    assert result.encoder_lines == 4096
    assert result.controller_config.current_filter_gain == 1.0  # the nominal 0.05 A noise
    assert len(result.runs) == 2 and result.electrical.condition < 100


def settle_ratio(ctrl_pars, plant, case, cc=None):
    run = run_drive_step(ctrl_pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, duration=0.05, plant_pars=plant,
                         x_init=case.x_init, seed=case.index, controller_config=cc)
    T_opt = AbstractSTPM(plant).solve(case.x_init_for(DrivePars(), plant), case.x3_ref, case.d, target="band").T
    return run.settle_time(band_halfwidth(plant)) / T_opt, abs(run.final_state()[3] - case.x3_ref)


def test_the_default_controller_on_the_identified_parameters_settles_like_on_the_nominal_plant(pars, plant, result):
    case = generate_cases(pars, 2, 0)[1]
    before, err_before = settle_ratio(pars, plant, case)
    after, err_after = settle_ratio(result.pars, plant, case, result.controller_config)
    assert after <= 3.0 and err_after < band_halfwidth(pars)[3], (after, err_after)
    assert not before <= 3.0 and err_before > 0.5, (before, err_before)  # the nominal model misses


def test_noise_and_encoder_are_measured(pars):
    r = commission(pars, pars, noise_std=0.2, plant_config=PlantConfig(encoder_lines=1024),
                   config=CommissioningConfig(noise_periods=4000))
    assert r.encoder_lines == 1024 and r.controller_config.kalman.encoder_lines == 1024
    assert r.current_noise == pytest.approx(0.2, rel=0.03)
    g = r.controller_config.current_filter_gain
    assert r.current_noise * math.sqrt(g / (2 - g)) == pytest.approx(0.05, rel=1e-9)


def test_current_gain_for_noise():
    assert current_gain_for_noise(0.0) == 1.0 and current_gain_for_noise(0.06) == 1.0  # dead band
    g = current_gain_for_noise(0.1)
    assert 0.1 * math.sqrt(g / (2 - g)) == pytest.approx(0.05)
    with pytest.raises(InputError):
        current_gain_for_noise(float("nan"))


def test_encoder_lines_from_log():
    counts = np.cumsum(np.r_[0, np.random.default_rng(0).integers(0, 4, 500)])
    theta = np.mod(counts * 2 * np.pi / 2000, 2 * np.pi)  # wraps through the revolution
    assert encoder_lines_from_log(theta) == 2000
    with pytest.raises(InputError):
        encoder_lines_from_log(np.zeros(10))


def test_electrical_fit_is_exact_on_noise_free_synthetic_data(pars):
    """Data made from the voltage equations themselves (midpoint currents, Euler step)."""
    rng = np.random.default_rng(1)
    N, h = 400, pars.h
    L_d, L_q, r_s, psi = 0.009, 0.012, 2.5, 0.2
    omega = 200 + 50 * np.sin(np.arange(N) * 0.05)
    theta = np.cumsum(omega) * h
    i_dq = np.zeros((N, 2))
    i_dq[0] = (-1.0, 3.0)
    v_dq = rng.uniform(-150, 150, (N, 2))
    for k in range(N - 1):  # solve the midpoint equations for i[k+1]
        w = 0.5 * (omega[k] + omega[k + 1])
        M = np.array([[L_d / h + r_s / 2, -w * L_q / 2], [w * L_d / 2, L_q / h + r_s / 2]])
        rhs = v_dq[k] - np.array([(-L_d / h + r_s / 2) * i_dq[k, 0] - w * L_q / 2 * i_dq[k, 1],
                                  w * L_d / 2 * i_dq[k, 0] + (-L_q / h + r_s / 2) * i_dq[k, 1] + w * psi])
        i_dq[k + 1] = np.linalg.solve(M, rhs)
    # to phase quantities: currents at theta[k], voltages at the period's middle angle
    def inv_park(x, th):
        c, s = np.cos(th), np.sin(th)
        return np.column_stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1]])

    def to_abc(ab):
        return np.column_stack([ab[:, 0], -0.5 * ab[:, 0] + np.sqrt(3) / 2 * ab[:, 1],
                                -0.5 * ab[:, 0] - np.sqrt(3) / 2 * ab[:, 1]])

    i_abc = to_abc(inv_park(i_dq, theta))
    v_ab = inv_park(v_dq, theta + 0.5 * h * omega)
    v_dc = 560.0
    duty = 0.5 + to_abc(v_ab) / v_dc  # sum-free part of the duty gives exactly these voltages
    fit = electrical_least_squares(h, i_abc, duty, v_dc, theta, omega)
    for got, want in ((fit.L_d, L_d), (fit.L_q, L_q), (fit.r_s, r_s), (fit.psi_m, psi)):
        assert got == pytest.approx(want, rel=1e-6)
    assert fit.residual_rms < 1e-6


def test_bad_logs_and_parameters_are_refused(pars):
    with pytest.raises(InputError):
        electrical_least_squares(pars.h, np.zeros((5, 3)), np.zeros((5, 3)), 560.0, np.zeros(5), np.zeros(5))
    x = np.zeros((50, 3))
    x[3, 0] = np.nan
    with pytest.raises(InputError):
        electrical_least_squares(pars.h, x, np.zeros((50, 3)), 560.0, np.zeros(50), np.zeros(50))
    with pytest.raises(InputError):
        corrected_mechanics(pars, [0.1, -1.0, 0.0])
    with pytest.raises(InputError):
        identified_pars(pars, [0, 0, 0], ElectricalFit(L_d=-1.0, L_q=0.01, r_s=2.0, psi_m=0.2, residual_rms=0.0,
                                                       n=10, condition=1.0))
    with pytest.raises(UnreachableReferenceError):
        commission(pars, config=CommissioningConfig(levels=(5.0, 50.0)))


def test_identified_pars_rescales_the_mechanics_by_the_torque_constant(pars):
    """One-pass use: the filter measured J and c in the model's torque units."""
    fit = ElectricalFit(L_d=pars.L_d, L_q=pars.L_q, r_s=pars.r_s, psi_m=0.9 * pars.psi_m, residual_rms=0.0, n=10,
                        condition=1.0)
    got = identified_pars(pars, [0.25, 0.0, -0.2], fit)
    assert got.J_m == pytest.approx(0.9 * pars.J_m / 1.25)
    assert got.J_l == pytest.approx(0.9 * pars.J_l)
    assert got.c == pytest.approx(0.9 * 0.8 * pars.c)
    assert got.psi_m == pytest.approx(0.9 * pars.psi_m)


def test_cli_commission_writes_the_identified_parameters(tmp_path, capsys):
    import json

    from tscontrol.cli import main

    out = tmp_path / "identified.toml"
    assert main(["commission", "--plant-scale", "J_l=1.2,L_q=0.8", "--json", "--save", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert all(abs(e) < 0.03 for e in rep["relative_error"].values()), rep["relative_error"]
    got = DrivePars.from_toml(out)
    assert got.J_l == pytest.approx(rep["identified"]["J_l"]) and got.L_q == pytest.approx(rep["identified"]["L_q"])


@pytest.mark.parametrize("argv", [["--plant-scale", "J_x=2"], ["--plant-scale", "c=0"], ["--plant-scale", "h=2"],
                                  ["--noise", "-1"], ["--plant-params", "/nonexistent/drive.toml"]])
def test_cli_commission_bad_input_exits_2_with_one_line(argv, capsys):
    from tscontrol.cli import main

    assert main(["commission", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tscontrol: error:")


def test_the_deployed_filter_takes_the_quantisation_bound_for_a_coarse_encoder(pars):
    """A 1024-line encoder, a case that ends near standstill (one count per 9 ms): with the
    uniform-distribution variance q^2/12 its T_s estimate wanders at the band edge; with the
    bound's (q/2)^2, the deployed choice, it settles within 3x.  Shown with the SQTOC the choice
    was made with (``SQTOCConfig.equilibrium``, which holds ``x_ss`` with the LQR on that
    estimate); the settle-aware default settles both within 1.1x on this case."""
    import dataclasses

    from tscontrol.control.sqtoc import SQTOCConfig
    from tscontrol.sim.commissioning import DEPLOYED_R_SCALE

    pc = PlantConfig(encoder_lines=1024)
    r = commission(pars, pars, plant_config=pc)
    assert r.controller_config.kalman.r_scale == DEPLOYED_R_SCALE == 3.0
    case = generate_cases(pars, 1, 0)[0]
    deployed = dataclasses.replace(r.controller_config, sqtoc=SQTOCConfig.equilibrium())
    uniform = dataclasses.replace(deployed, kalman=dataclasses.replace(deployed.kalman, r_scale=1.0))
    ratios = []
    for cc in (uniform, deployed):
        run = run_drive_step(r.pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, duration=0.05, x_init=case.x_init,
                             seed=case.index, controller_config=cc, plant_config=pc)
        T_opt = AbstractSTPM(pars).solve(case.x_init, case.x3_ref, case.d, target="band").T
        ratios.append(run.settle_time(band_halfwidth(pars)) / T_opt)
    assert ratios[0] > 3.0 and ratios[1] <= 3.0, ratios


def test_a_case_state_in_the_plant_coordinates(pars):
    """Same physical state (T_e, slip, T_s); x1 on the plant's own invariant."""
    c = generate_cases(pars, 3, 0, mismatch=0.2)[2]
    plant = c.plant_pars(pars)
    x = c.x_init_for(pars, plant)
    a = plant.abstract
    assert (x[0], x[2], x[3]) == (c.x_init[0], c.x_init[2], c.x_init[3])
    assert x[1] == pytest.approx(a.k1 * (x[0] - a.sigma * x[3]), abs=1e-12)
    assert abs(x[1] - c.x_init[1]) > 1e-3  # the nominal x1 is off the plant's invariant
    assert c.x_init_for(pars, pars) == c.x_init
