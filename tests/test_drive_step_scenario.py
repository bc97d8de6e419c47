"""Scenarios on the full drive with the whole cascade (SQTOC + LQR, PTC, Kalman filter, PI)."""

import math

import numpy as np
import pytest

from tscontrol import DrivePars
from tscontrol.sim.scenarios import get_loop, run_drive_step, run_speed_scenario

KEYS = {"time_to_band", "overshoot", "max_i_s_ratio", "max_duty", "hexagon_violation", "max_T_s_estimation_error"}


@pytest.mark.parametrize("plant", ["drive-avg", "drive-pwm"])
def test_fig4_step_reaches_the_band_with_no_current_above_I_max(pars, plant):
    """Fig. 4: T_s* 0 -> -7.3 Nm, 90 % of u_hat, 4096-line encoder, 0.05 A current noise."""
    run = run_drive_step(pars, -7.3, plant=plant, duration=0.05)
    m = run.metrics()
    assert KEYS <= set(m)
    assert m["time_to_band"] < 0.045  # enters the band of tscontrol.targets and stays
    assert m["max_i_s_ratio"] <= 1.0  # sampled currents
    assert m["max_i_s_peak_ratio"] <= 1.0  # including the PWM ripple at the switching instants
    assert m["hexagon_violation"] == 0.0
    assert 0.0 <= m["min_duty"] and m["max_duty"] <= 1.0
    assert m["max_T_s_estimation_error"] < 0.5
    # the step really used the torque limit (time-optimal behaviour)
    assert np.abs(run.T_e).max() > 0.95 * pars.abstract.x0_hat * 0.98
    assert abs(np.mean(run["T_s"][-200:]) + 7.3) < 0.15


def test_plant_mismatch_reuses_the_compiled_loop(pars):
    loop = get_loop(pars, "drive-avg")
    run = run_drive_step(pars, 4.0, x3_from=-2.0, d=1.0, omega_l0=100.0, duration=0.01,
                         plant_pars=pars.scaled(J_m=1.1, c=0.9))
    assert get_loop(pars, "drive-avg") is loop
    assert run.plant_pars.J_m == pytest.approx(1.1 * pars.J_m)
    assert run["omega_l"][0] == pytest.approx(100.0)
    assert np.isfinite(run.metrics()["overshoot"])


def test_start_from_an_oscillating_abstract_state(pars):
    a = pars.abstract
    T_e, T_s, x2 = 2.0, 0.5, 8.0
    x_init = [T_e, a.k1 * (T_e - a.sigma * T_s), x2, T_s]
    run = run_drive_step(pars, -3.0, x_init=x_init, duration=0.002, noise_std=0.0)
    assert run["T_s"][0] == pytest.approx(T_s)
    assert run["omega_m"][0] - run["omega_l"][0] == pytest.approx(x2)
    assert run.T_e[0] == pytest.approx(T_e, abs=1e-6)


def test_fig5_speed_startup_reversal_and_load_impact(pars):
    run = run_speed_scenario(pars, plant="drive-avg", duration=1.0)
    m = run.metrics()
    omega_ref = 2 * math.pi * 50
    assert m["startup_settling_time"] < 0.2
    assert m["reversal_settling_time"] < 0.3
    assert m["load_settling_time"] < 0.2
    assert m["max_i_s_ratio"] <= 1.0 and m["hexagon_violation"] == 0.0
    assert abs(run["omega_l"][-1] + omega_ref) < 0.02 * omega_ref
    # the PI output stays inside the reachable references for the estimated load
    a = pars.abstract
    assert np.all(np.abs(a.sigma * run["T_s_ref"] - (a.sigma - 1) * run["T_l_hat"]) <= a.x0_hat + 1e-9)


def test_cli_drive_step_and_speed(tmp_path, capsys):
    import json

    from tscontrol.cli import main

    png, csv = tmp_path / "fig4.png", tmp_path / "fig4.csv"
    assert main(["simulate", "step", "--plant", "drive-pwm", "--ref", "-7.3", "--duration", "0.012", "--json",
                 "--no-optimal", "--plot", str(png), "--csv", str(csv)]) == 0
    rep = json.loads(capsys.readouterr().out)
    for k in ("time_to_band", "optimal_time_abstract", "optimal_time_drive", "overshoot", "max_i_s_ratio",
              "max_duty", "hexagon_violation", "max_T_s_estimation_error"):
        assert k in rep
    assert rep["plant"] == "drive-pwm" and rep["hexagon_violation"] == 0.0
    assert png.stat().st_size > 10_000 and csv.read_text().startswith("t,T_l,v_dc")
    png5 = tmp_path / "fig5.png"
    assert main(["simulate", "speed", "--duration", "0.3", "--plot", str(png5)]) == 0
    assert "settling" in capsys.readouterr().out and png5.stat().st_size > 10_000
    assert main(["simulate", "step", "--plant", "drive-avg", "--ref", "-30"]) == 2
    assert "unreachable" in capsys.readouterr().err


def test_dc_link_dip_keeps_voltage_and_current_limits(pars):
    """The dc link sags to 480 V during the step (the SQTOC still plans with 560 V): the PTC
    modulates at the measured v_dc, so the voltage stays in the hexagon and the current under I_max."""
    run = run_drive_step(pars, -7.3, plant="drive-pwm", duration=0.03, v_dc_profile=lambda t: 480.0 if t > 0.001 else 560.0)
    m = run.metrics()
    assert m["hexagon_violation"] == 0.0 and m["max_i_s_ratio"] <= 1.0
    assert m["time_to_band"] < 0.025


def test_encoder_offset_commissioned(pars):
    """An encoder whose zero is 1.0 rad el. off the d axis: with the offset in the controller
    the step is as good as with an aligned encoder."""
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.sim.plants import PlantConfig

    ref = run_drive_step(pars, -7.3, duration=0.02).metrics()
    m = run_drive_step(pars, -7.3, duration=0.02, plant_config=PlantConfig(encoder_offset=1.0),
                       controller_config=ControllerConfig(encoder_offset=1.0)).metrics()
    assert m["time_to_band"] == pytest.approx(ref["time_to_band"], abs=3 * pars.h)
    assert m["max_i_s_ratio"] <= 1.0
    assert m["max_T_s_estimation_error"] < 0.1  # measured 0.018 Nm (aligned: 0.028 Nm)
    # negative control: the plant has the offset, the controller does not -> the field is
    # 1 rad off, the step never reaches the band and the Kalman filter loses T_s
    # (measured: time to band inf, T_s estimation error 4.6 Nm)
    bad = run_drive_step(pars, -7.3, duration=0.02, plant_config=PlantConfig(encoder_offset=1.0)).metrics()
    assert not bad["time_to_band"] < 2 * ref["time_to_band"]
    assert bad["max_T_s_estimation_error"] > 1.0


def test_fig4_capture_under_way_is_not_broken_off_with_the_hysteresis(pars):
    """Fig. 4 on drive-pwm (the noise seed of ``examples/fig4_step.py``): without the capture's
    hysteresis (the default, ``capture_hold = 0``) the estimate's noise takes the capture's ramp
    out of its region for a period and the time-optimal law reverses the torque there; with it
    (``capture_hold = 3``, opt-in) the capture runs from its start to the LQR's takeover, and the
    step settles within 1.05 times the full drive's settle optimum (issue goal; measured 1.034,
    1.052 without).  So does the default with the opt-in current margin derived from the noise
    (``ControllerConfig(current_margin=None)``: 0.9918 instead of 0.98, the planning torque limit
    15.36 Nm instead of 15.17 Nm; measured 1.043)."""
    from tscontrol.cases import step_case
    from tscontrol.compare.evaluate import drive_optimum
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.sqtoc import MODES, SQTOCConfig

    def run(cfg):
        r = run_drive_step(pars, -7.3, plant="drive-pwm", duration=0.012, controller_config=cfg, jit=False)
        mo = r["sqtoc_mode"].astype(int)
        start = np.flatnonzero(mo == MODES["capture"])[0]
        lqr = np.flatnonzero(mo == MODES["lqr"])
        breaks = int(np.sum(mo[start:lqr[0] if lqr.size else len(mo)] != MODES["capture"]))
        return r.metrics()["time_to_band"], breaks

    T_opt, status = drive_optimum(step_case(pars, -7.3, 0.0, 0.0), pars, "settle")
    assert status == "Solve_Succeeded"
    T_hold, breaks_hold = run(ControllerConfig(sqtoc=SQTOCConfig(capture_hold=3.0)))
    T_none, breaks_none = run(ControllerConfig())
    assert breaks_hold == 0 and breaks_none >= 1
    assert T_hold < T_none and T_hold <= 1.05 * T_opt
    T_derived, _ = run(ControllerConfig(current_margin=None))
    assert T_derived < T_none and T_derived <= 1.05 * T_opt


#: Drive 5 of ``benchmarks/bench_drives.py`` (seed 0): a 2.8 Nm/rad shaft, its 30 % step's capture
#: lasts hundreds of periods.
DRIVE_5 = dict(p=4, r_s=1.1832183322843246, psi_m=0.10101547400035306, L_d=0.0074923602780054025,
               L_q=0.021960754100304253, J_m=0.0011638700341678407, J_l=0.00086693649606656, c=2.7859960634167726,
               h=4.485130445092554e-05, v_dc=502.27591991076406, I_max=10.409906856790288)


def test_the_in_band_hold_keeps_a_long_capture_through_the_estimates_noise():
    """Drive 5's 30 % step (-1.1688 Nm) on drive-avg with 0.05 A current noise (the sweep's seed
    0): the state enters the band at its settle optimum (14.86 ms), but 30 ms later the noise
    takes the held capture's estimated peak past its bound, and the law's one-period reversals,
    alternating with the capture, throw the torque out of its band (the step settles at 33.9 ms,
    2.28x).  With the opt-in in-band hold (``SQTOCConfig.capture_hold_band``) the capture goes
    on inside the band and the step settles at 14.6 ms.  Both with the current observer at
    ``g = 1``, which rule 5 of the derived tuning gave this drive before it took in the ``x1``
    band; with today's derived gain (0.39, a quieter estimate) the default settles at 14.6 ms too."""
    import dataclasses

    from tscontrol.control.sqtoc import MODES
    from tscontrol.control.tuning import default_controller_config

    drive = DrivePars(**DRIVE_5)
    derived = default_controller_config(drive)
    assert derived.current_filter_gain == pytest.approx(0.389, abs=0.001)
    cc = dataclasses.replace(derived, current_filter_gain=1.0)
    held = dataclasses.replace(cc, sqtoc=dataclasses.replace(cc.sqtoc, capture_hold_band=True))
    runs = {cfg.sqtoc.capture_hold_band: run_drive_step(drive, -1.1688, duration=0.06, seed=0, controller_config=cfg,
                                                        jit=False) for cfg in (cc, held)}
    T = {k: r.metrics()["time_to_band"] for k, r in runs.items()}
    assert T[True] < 0.016 < 0.03 < T[False]
    k_in = int(np.searchsorted(runs[True].t, runs[True].t_step + T[True]))
    assert MODES["reversal"] not in runs[True]["sqtoc_mode"][k_in:]
    assert MODES["reversal"] in runs[False]["sqtoc_mode"][k_in:]


#: Drive 195 of ``benchmarks/bench_drives.py`` (seed 0): a 23 Hz shaft whose ``x1`` band sets the
#: capture's swing half-width (``w1/(k1 sigma)`` 0.45 Nm against the ``x3`` band's 0.62 Nm).
DRIVE_195 = dict(p=3, r_s=5.7973809134950605, psi_m=0.08172344277578715, L_d=0.011808803135758538,
                 L_q=0.025486398575308218, J_m=0.003148382717381834, J_l=0.019869043720527398, c=56.75618437214296,
                 h=2.8565117932836116e-05, v_dc=501.5517179537853, I_max=30.62231499157991)


def test_the_capture_keeps_x1_in_its_band_against_the_torques_scatter():
    """Drive 195's 30 % step (-9.078 Nm) on drive-avg with 0.05 A current noise (the sweep's seed
    0): the capture holds its swing within the ``x1`` band's half-width less the estimate's margin
    only, and the true torque's scatter about the torque held (3 standard deviations: 0.50 of that
    half-width) moves ``x1 = k1 (x0 - sigma x3)`` out of its band again and again along the
    capture (1.85x its settle optimum, 1.01x without the noise).  With ``capture_x1_scatter``
    (opt-in) the swing keeps room for the scatter and the step settles at 1.03x."""
    import dataclasses

    from tscontrol.control.controller import deployed_sqtoc_config, planning_pars
    from tscontrol.control.sqtoc import settle_halfwidth, settle_margin
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.targets import band_halfwidth

    drive = DrivePars(**DRIVE_195)
    cc = default_controller_config(drive)
    on = dataclasses.replace(cc, sqtoc=dataclasses.replace(cc.sqtoc, capture_x1_scatter=True))
    pp, a = planning_pars(drive, cc), drive.abstract
    assert settle_halfwidth(pp) == pytest.approx(band_halfwidth(pp)[2] / (pp.abstract.k1 * pp.abstract.sigma))
    shares = {k: settle_margin(pp, deployed_sqtoc_config(drive, c))[1] for k, c in (("off", cc), ("on", on))}
    assert shares["off"] > 0.9 and 0.4 < shares["on"] < 0.5, shares
    # the sweep's reference: the abstract settle optimum
    T_opt = AbstractSTPM(drive).solve(np.asarray(steady_state(a, 0.0, 0.0), float), -9.078, 0.0, target="settle").T
    T = {k: run_drive_step(drive, -9.078, duration=0.1233, seed=0, controller_config=c).metrics()["time_to_band"]
         for k, c in (("off", cc), ("on", on))}
    assert T["on"] <= 1.1 * T_opt < 1.5 * T_opt < T["off"], (T, T_opt)
