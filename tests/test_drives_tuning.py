"""The tuning derived from the drive (tscontrol.control.tuning, issue 16)."""

import dataclasses
import math

import numpy as np
import pytest

from tscontrol import DrivePars
from tscontrol.control.controller import ControllerConfig, current_jitter_std, current_margin, planning_pars
from tscontrol.control.kalman import KalmanConfig
from tscontrol.control.speed import SpeedPIConfig, pi_gains
from tscontrol.control.tuning import (
    TuningConfig, current_gain_for_noise, decay_rate, default_controller_config, derive_tuning,
    derived_controller_config, encoder_cycle_level, encoder_limit_cycles, noise_level, nominal_current_noise,
    load_torque_noise, speed_cascade_jacobian, speed_cascade_rates, torque_constant, torque_mode_config,
    torque_noise_share,
)
from tscontrol.control.sqtoc import max_torque_gradient
from tscontrol.targets import band_halfwidth
from tscontrol.errors import InputError, ParameterError

TABLE1 = DrivePars()
#: Drive 23 of ``benchmarks/bench_drives.py`` (seed 0): a narrow torque band against its
#: torque constant (0.05 A of current noise is 0.60 of the band's half-width, Table 1 0.16).
NOISY = DrivePars(p=7, r_s=5.703132262710874, psi_m=0.4652029963412848, L_d=0.010644571691529724,
                  L_q=0.01586514489315329, J_m=0.0011999236191664344, J_l=0.0015769965587764622,
                  c=326.4486413844483, h=6.318147799662388e-05, v_dc=717.4941019792003, I_max=4.164107896828042)
#: Drive 67 of ``benchmarks/bench_drives.py`` (seed 0): an estimate too noisy for the capture's
#: margin (``estimate_std`` 0.56 of the x3 band's half-width), so the paper's Gamma runs with the
#: LQR (rule 6 of the derived tuning).
UNCERTIFIED = DrivePars(p=3, r_s=2.7527597174142158, psi_m=0.6076030606880439, L_d=0.004206532991900834,
                        L_q=0.01279115267980134, J_m=0.0074529226323765945, J_l=0.003244559026750672,
                        c=177.42410950503384, h=0.00010798912811609488, v_dc=533.333269842805,
                        I_max=10.22096534821551)
#: The drives of issue 16 that chatter at standstill with Table 1's speed PI.
DRIVES = {"c800": DrivePars(c=800.0), "J x2": TABLE1.scaled(J_m=2.0, J_l=2.0), "v_dc 320": DrivePars(v_dc=320.0)}


def test_the_cascade_jacobian_is_affine_in_the_pi_gains():
    pars = DRIVES["c800"]
    a = speed_cascade_jacobian(pars, ControllerConfig())
    b = speed_cascade_jacobian(pars, ControllerConfig(speed=SpeedPIConfig(f_n=3.0, zeta=0.7)))
    assert (b.K_p, b.K_i) != (a.K_p, a.K_i)
    np.testing.assert_allclose(a.jacobian(b.K_p, b.K_i), b.J, rtol=0, atol=1e-12 * np.abs(b.J).max())
    # at the gains it was built with, the cascade is its own Jacobian
    np.testing.assert_array_equal(a.jacobian(a.K_p, a.K_i), a.J)


def test_table1_speed_cascade_has_the_growing_resonance_mode_of_the_diagnosis():
    c = speed_cascade_jacobian(TABLE1, ControllerConfig())
    ev = speed_cascade_rates(c, c.K_p, c.K_i)
    k = int(np.argmax(np.abs(ev)))
    assert abs(ev[k]) > 1.0  # unstable: grows at about 7 1/s ...
    assert math.log(abs(ev[k])) / TABLE1.h == pytest.approx(7.1, abs=0.5)
    assert abs(np.angle(ev[k])) / (2 * math.pi * TABLE1.h) == pytest.approx(53.2, abs=1.0)  # ... at 53 Hz
    # a slower PI makes it decay
    assert decay_rate(c, *pi_gains(TABLE1, SpeedPIConfig(f_n=4.0))) > 15.0


def test_table1_keeps_its_filter_tuning_and_its_defaults():
    t = derive_tuning(TABLE1)
    assert t.sigma_Te == 0.03 and t.sigma_Tl_rate == 0.5  # the rules are scaled from Table 1
    assert t.leave_fraction == 2.0 or t.noise_level <= 0.1 * 0.05
    assert default_controller_config(TABLE1) == ControllerConfig()  # the scenarios' Table 1 stays


@pytest.mark.parametrize("name", sorted(DRIVES))
def test_derived_pi_makes_the_linearised_cascade_decay_where_table1_pi_does_not(name):
    pars = DRIVES[name]
    t = derive_tuning(pars)
    tc = TuningConfig()
    assert t.speed_refusal is None
    assert 0 < t.f_n <= pars.abstract.f_c / 6 + 1e-12
    c = speed_cascade_jacobian(pars, t.config)
    K_p, K_i = pi_gains(pars, t.config.speed)
    rate = decay_rate(c, K_p, K_i)
    assert rate >= tc.decay_fraction * 2 * math.pi * t.f_n * (1 - 1e-9)  # the stated margin
    rho = float(np.max(np.abs(speed_cascade_rates(c, K_p, K_i))))
    assert rho <= 1.0 - t.margin + 1e-12 and t.margin > 0
    # Table 1's 8.67 Hz on the same filter: growing (J x2, v_dc 320) or short of the margin (c800)
    rate_table1 = decay_rate(c, *pi_gains(pars, SpeedPIConfig()))
    assert rate_table1 < tc.decay_fraction * 2 * math.pi * 8.67
    if name != "c800":
        assert rate_table1 < 0.0


def test_noise_level_is_brought_under_the_target_by_the_hand_back_level():
    pars = DRIVES["v_dc 320"]
    t = derive_tuning(pars)
    assert noise_level(pars, ControllerConfig()) > 0.1 * 0.05  # the defaults: over the target
    assert t.leave_fraction > 2.0 and t.config.sqtoc.lqr.leave_fraction == t.leave_fraction
    assert noise_level(pars, t.config) == pytest.approx(t.noise_level)
    assert t.noise_level <= 0.1 * 0.05 * (1 + 1e-9)


def test_sigma_Te_follows_the_current_noise_through_the_torque_constant():
    pars = DrivePars(psi_m=0.452)  # twice Table 1's torque constant
    assert derive_tuning(pars, noise=0.05).sigma_Te == pytest.approx(0.06)
    assert derive_tuning(pars, noise=0.1).sigma_Te == pytest.approx(0.12)
    # a noiseless sensor: the floor of model errors
    assert derive_tuning(pars, noise=0.0).sigma_Te == pytest.approx(1e-3 * pars.abstract.x0_hat)


def test_current_observer_gain_brings_the_noise_back_to_table1s_share_of_the_torque_band():
    assert nominal_current_noise(TABLE1) == 0.05 and derive_tuning(TABLE1).current_filter_gain == 1.0
    for pars in DRIVES.values():  # Table 1's torque constant and torque band: g = 1 kept
        assert derive_tuning(pars).current_filter_gain == 1.0
    t = derive_tuning(NOISY)
    share = torque_noise_share(NOISY) * 0.05
    share1 = torque_noise_share(TABLE1) * 0.05
    # on both the torque band binds; Table 1's largest gradient is 1.045 k_t (its torque limit)
    assert share1 == pytest.approx(max_torque_gradient(TABLE1) * 0.05 / band_halfwidth(TABLE1)[0], rel=1e-15)
    assert max_torque_gradient(TABLE1) == pytest.approx(1.045 * torque_constant(TABLE1), rel=1e-3)
    assert share == pytest.approx(0.60, abs=0.005) and share1 == pytest.approx(0.172, abs=0.001)
    g = t.current_filter_gain
    assert t.config.current_filter_gain == g == current_gain_for_noise(0.05, nominal_current_noise(NOISY))
    # the noise the observer passes, share sqrt(g/(2-g)), is Table 1's share
    assert share * math.sqrt(g / (2 - g)) == pytest.approx(share1, rel=1e-12)
    # within the dead band (1.25x Table 1's share) nothing changes; a lower base gain is kept
    assert derive_tuning(NOISY, noise=1.25 * nominal_current_noise(NOISY)).current_filter_gain == 1.0
    assert derive_tuning(NOISY, base=ControllerConfig(current_filter_gain=0.1)).current_filter_gain == 0.1


def test_the_derived_observer_gain_settles_the_noisy_drives_step():
    """The 30 % step of ``bench_drives.py`` on drive 23 with 0.05 A current noise: within the
    sweep's 1.5x of its optimum with the derived gain; about 20x with ``g = 1`` (the noise alone
    moves the torque out of its band)."""
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    a = NOISY.abstract
    ref = -round(0.3 * deployed_reachable_range(NOISY)[1], 4)
    T_opt = AbstractSTPM(NOISY).solve(np.asarray(steady_state(a, 0.0, 0.0), float), ref, 0.0, target="band").T
    cc = default_controller_config(NOISY)
    assert cc.current_filter_gain < 0.2
    for seed in (0, 1):
        run = run_drive_step(NOISY, ref, duration=0.03, noise_std=0.05, seed=seed)
        assert run.settle_time() <= 1.5 * T_opt, seed
    run = run_drive_step(NOISY, ref, duration=0.03, noise_std=0.05, seed=0,
                         controller_config=dataclasses.replace(cc, current_filter_gain=1.0))
    assert run.settle_time() > 5 * T_opt


def test_standstill_of_c800_stays_in_the_lqr_with_the_derived_tuning():
    from tscontrol.sim.scenarios import run_speed_scenario

    pars = DRIVES["c800"]
    for noise in (0.0, 0.05):  # issue 16's run (no noise), and the scenarios' 0.05 A
        run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=noise)
        late = run.t >= 0.005
        assert np.all(run["sqtoc_mode"][late] == 5), noise  # the LQR, no time-optimal mode
        assert np.abs(run.T_e[late]).max() <= 0.02 * pars.abstract.x0_hat, noise
    # Table 1's PI on the same drive fires the time-optimal law (the issue's finding)
    run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=0.0,
                             controller_config=ControllerConfig())
    assert np.any(run["sqtoc_mode"][run.t >= 0.005] != 5)


def test_the_cli_runs_c800_at_standstill_in_the_lqr(tmp_path):
    import json
    import subprocess
    import sys

    f = tmp_path / "c800.toml"
    f.write_text("c = 800.0\n")
    out = subprocess.run([sys.executable, "-m", "tscontrol", "simulate", "speed", "--params", str(f), "--speed", "0",
                          "--load-impact", "0", "--duration", "0.05", "--noise", "0", "--json"],
                         capture_output=True, text=True, check=True)
    rep = json.loads(out.stdout)
    assert set(rep["modes"]) == {"5"} and rep["max_abs_T_e"] < 0.02 * DRIVES["c800"].abstract.x0_hat


@pytest.mark.parametrize("kwargs", [dict(decay_fraction=0.0), dict(decay_fraction=1.0), dict(f_n_ratio=0.6),
                                    dict(f_n_min_ratio=0.2), dict(zeta=0.0), dict(zeta=math.nan),
                                    dict(noise_level_target=0.0), dict(min_load_rate_fraction=2.0),
                                    dict(max_leave_fraction=0.5), dict(uncertified_damping=1.0),
                                    dict(uncertified_damping=-0.1), dict(pi_noise_max=0.0),
                                    dict(pi_noise_max=math.inf)])
def test_tuning_choices_are_range_checked(kwargs):
    with pytest.raises(InputError, match="TuningConfig." + next(iter(kwargs))):
        TuningConfig(**kwargs)


@pytest.mark.parametrize("make, field", [
    (lambda: SpeedPIConfig(f_n=0.0), "f_n"), (lambda: SpeedPIConfig(zeta=-1.0), "zeta"),
    (lambda: SpeedPIConfig(margin=1.5), "margin"), (lambda: KalmanConfig(sigma_Te=-0.1), "sigma_Te"),
    (lambda: KalmanConfig(sigma_Tl_rate=math.inf), "sigma_Tl_rate"), (lambda: KalmanConfig(encoder_lines=2), "encoder_lines"),
    (lambda: KalmanConfig(r_scale=0.0), "r_scale"), (lambda: ControllerConfig(ref_margin=1.2), "ref_margin"),
    (lambda: ControllerConfig(current_margin=0.0), "current_margin"),
    (lambda: ControllerConfig(current_filter_gain=math.nan), "current_filter_gain"),
])
def test_config_fields_are_range_checked(make, field):
    with pytest.raises(InputError, match=field):
        make()


def test_the_derived_current_margin_is_three_sigma_of_the_current_noise():
    """``ControllerConfig(current_margin=None)`` (opt-in; the default is 0.98): ``1 - k s /
    I_max`` with ``s`` the true dq current's scatter about the PTC's target
    (:func:`current_jitter_std`) and ``k`` the SQTOC's ``margin_sigmas``; Table 1: 0.9918, the
    planning torque limit 15.36 Nm.  It follows the noise and the observer's gain, a given margin
    is used as it is, and a noise that leaves less than 0.8 of the current is refused, naming
    why."""
    assert current_margin(TABLE1, ControllerConfig()) == 0.98
    cc = ControllerConfig(current_margin=None)
    s = current_jitter_std(cc)
    assert s == pytest.approx(0.05 * math.sqrt(2.0 / 3.0), rel=1e-12)  # g = 1
    m = current_margin(TABLE1, cc)
    assert m == pytest.approx(1.0 - 3.0 * s / TABLE1.I_max, rel=1e-15)
    assert m == pytest.approx(0.99184, abs=1e-5)
    assert planning_pars(TABLE1, cc).abstract.x0_hat == pytest.approx(15.3608, abs=1e-4)
    assert current_margin(TABLE1, dataclasses.replace(cc, current_noise=0.0)) == 1.0
    assert m < current_margin(TABLE1, dataclasses.replace(cc, current_filter_gain=0.5)) < 1.0
    assert current_margin(TABLE1, dataclasses.replace(cc, sqtoc=dataclasses.replace(cc.sqtoc, margin_sigmas=2.0))) > m
    assert current_margin(TABLE1, dataclasses.replace(cc, current_margin=0.98)) == 0.98
    assert planning_pars(TABLE1, dataclasses.replace(cc, current_margin=1.0)).I_max == TABLE1.I_max
    with pytest.raises(ParameterError, match="current margin: 3 x the current noise"):
        current_margin(TABLE1, dataclasses.replace(cc, current_noise=2.0))


def test_derive_rejects_bad_noise_and_the_adaptive_filter():
    with pytest.raises(InputError, match="noise"):
        derive_tuning(DRIVES["c800"], noise=-0.1)
    with pytest.raises(InputError, match="linear Kalman"):
        derive_tuning(DRIVES["c800"], base=ControllerConfig.adaptive())


def test_torque_mode_config_is_the_default_config_but_the_speed_pi():
    """The torque-mode checks' configuration (no speed-PI derivation) is the default one in
    every other field, on Table 1 (its defaults) and on the issue's drives; the same errors."""
    from tscontrol.control.tuning import torque_mode_config

    assert torque_mode_config(TABLE1) == default_controller_config(TABLE1) == ControllerConfig()
    base = ControllerConfig(current_filter_gain=0.5)
    for pars in DRIVES.values():
        for b in (None, base):
            full, torque = default_controller_config(pars, b), torque_mode_config(pars, b)
            assert torque != full and torque.speed == (b or ControllerConfig()).speed
            assert dataclasses.replace(torque, speed=full.speed) == full
    with pytest.raises(InputError, match="noise"):
        torque_mode_config(DRIVES["c800"], noise=-0.1)
    with pytest.raises(InputError, match="linear Kalman"):
        torque_mode_config(DRIVES["c800"], base=ControllerConfig.adaptive())


def test_derived_config_keeps_what_is_not_derived():
    from tscontrol.control.sqtoc import SQTOCConfig

    base = ControllerConfig(sqtoc=SQTOCConfig(back_emf=True), current_filter_gain=0.5)
    cc = derived_controller_config(DRIVES["J x2"], base=base)
    assert cc.sqtoc.back_emf and cc.current_filter_gain == 0.5
    assert dataclasses.replace(cc, kalman=base.kalman, speed=base.speed, sqtoc=base.sqtoc,
                               planning_modulation_margin=None) == base


def test_cli_codegen_bakes_in_the_tuning_the_simulators_use(tmp_path):
    """`tscontrol codegen --params` writes the controller of the drive's derived tuning (the one
    `tscontrol simulate` runs), not Table 1's: its C equals generate_controller with
    default_controller_config and differs from the one with ControllerConfig()."""
    from tscontrol.cli import main
    from tscontrol.codegen import generate_controller

    pars = DRIVES["c800"]
    pfile = tmp_path / "c800.toml"
    pars.to_toml(pfile)
    assert main(["codegen", "--params", str(pfile), "--out", str(tmp_path / "cli")]) == 0
    derived = generate_controller(pars, tmp_path / "derived", controller_config=default_controller_config(pars))
    table1 = generate_controller(pars, tmp_path / "table1", controller_config=ControllerConfig())
    src = {d: (tmp_path / d / "tscontrol_casadi.c").read_text() for d in ("cli", "derived", "table1")}
    assert src["cli"] == src["derived"] != src["table1"]


def test_damped_lqr_config_raises_the_x3_weight_to_the_damping_and_never_lowers_it():
    from tscontrol.control.lqr import LQRConfig, damped_lqr_config, lqr_design, shaft_damping

    base = LQRConfig()
    z0 = shaft_damping(lqr_design(TABLE1, base), TABLE1.h)
    assert z0 == pytest.approx(0.143, abs=0.001)  # Bryson's weights on the band: the same on every drive
    for pars in (TABLE1, UNCERTIFIED):
        for zeta in (0.25, 0.4):
            cfg = damped_lqr_config(pars, base, zeta)
            assert cfg.q_scale[:2] == base.q_scale[:2] and cfg.q_scale[2] > base.q_scale[2]
            assert (cfg.r_frac, cfg.enter_fraction, cfg.leave_fraction) == (base.r_frac, base.enter_fraction,
                                                                            base.leave_fraction)
            z = shaft_damping(lqr_design(pars, cfg), pars.h)
            assert zeta <= z <= zeta + 0.002
        assert damped_lqr_config(pars, base, 0.1) is base  # already damped enough: unchanged


def test_rule6_damps_the_lqr_only_where_the_capture_is_not_certified():
    t1 = derive_tuning(TABLE1)
    assert t1.capture_certified and t1.config.sqtoc.lqr.q_scale == ControllerConfig().sqtoc.lqr.q_scale
    assert t1.lqr_damping == pytest.approx(0.143, abs=0.001)
    t = derive_tuning(UNCERTIFIED)
    assert not t.capture_certified
    assert t.lqr_damping == pytest.approx(0.25, abs=0.002) and t.config.sqtoc.lqr.q_scale[2] > 0.3
    assert any("rule 6" in n for n in t.notes)
    # with the rule off the weights are base's, and the rest of the derivation is the same rules
    off = derive_tuning(UNCERTIFIED, config=TuningConfig(uncertified_damping=0.0))
    assert off.config.sqtoc.lqr.q_scale == ControllerConfig().sqtoc.lqr.q_scale
    assert off.lqr_damping == pytest.approx(0.142, abs=0.001) and not any("rule 6" in n for n in off.notes)


def test_rule6_settles_the_uncertified_drives_step_and_keeps_its_standstill():
    """The 30 % step of ``bench_drives.py`` on drive 67 with 0.05 A current noise: within the
    sweep's 1.5x of its settle optimum with the damped LQR (measured 1.32x without rule 9, 1.13x
    if the LQR may also take over outside its band-keeping set); above 4x with the weights as
    given, without rule 9 and with the LQR free to take over anywhere in its region (measured
    6.0x: the LQR takes over a swing it damps at 0.14); the band-keeping entry alone, which the
    uncertified fallback keeps, brings that within 1.5x (1.38x).  Rule 9's slower load estimate
    alone brings it within 1.5x too (1.11x: the load estimate's noise no longer reaches the
    torque it holds).  At standstill it stays in the LQR within 2 % of x0_hat."""
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step, run_speed_scenario

    pars = UNCERTIFIED
    a = pars.abstract
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    T_opt = AbstractSTPM(pars).solve(np.asarray(steady_state(a, 0.0, 0.0), float), ref, 0.0, target="settle").T
    for seed in (0, 1):
        run = run_drive_step(pars, ref, duration=0.032, noise_std=0.05, seed=seed)
        assert run.settle_time() <= 1.5 * T_opt, seed
    anywhere = ControllerConfig(sqtoc=dataclasses.replace(ControllerConfig().sqtoc, lqr_band_entry=False))
    for tc, base, late_step in ((TuningConfig(uncertified_damping=0.0, rest_load_torque=1.0), anywhere, True),
                                (TuningConfig(uncertified_damping=0.0, rest_load_torque=1.0), None, False),
                                (TuningConfig(rest_load_torque=1.0), anywhere, False),
                                (TuningConfig(rest_load_torque=1.0), None, False),
                                (TuningConfig(uncertified_damping=0.0), None, False)):
        run = run_drive_step(pars, ref, duration=0.032, noise_std=0.05, seed=0,
                             controller_config=derived_controller_config(pars, base=base, config=tc))
        assert (run.settle_time() > 4 * T_opt) if late_step else (run.settle_time() <= 1.5 * T_opt), (tc, base)
    run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=0.05)
    late = run.t >= 0.005
    assert np.all(run["sqtoc_mode"][late] == 5)
    assert np.abs(run.T_e[late]).max() <= 0.02 * a.x0_hat


#: Table 1 with an inverse-salient rotor (``L_d/L_q = 4.05``): MTPA needs ``i_d > 0``, and a share
#: of the voltage goes to the slow d axis (as on drives 29, 33 and 36 of ``benchmarks/bench_drives.py``).
SALIENT = DrivePars(L_d=0.045)


def _slew_factor_by_bisection(pars, n=64):
    """Independent of :func:`mtpa_slew_factor`: MTPA by finite differences of ``mtpa_currents`` and
    ``mtpa_torque``, the torque rate at ``|v| = u_hat`` by bisection on the current's rate."""
    from tscontrol.params import mtpa_currents, mtpa_torque

    a = pars.abstract
    worst = np.inf
    for I in np.linspace(pars.I_max / n, pars.I_max, n):
        dI = 1e-6 * pars.I_max
        (d0, q0), (d1, q1) = mtpa_currents(pars, I - dI), mtpa_currents(pars, I + dI)
        did, diq = (d1 - d0) / (2 * dI), (q1 - q0) / (2 * dI)
        dT = (mtpa_torque(pars, I + dI) - mtpa_torque(pars, I - dI)) / (2 * dI)
        lo, hi = 0.0, 1e9
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if math.hypot(pars.L_d * did * mid, pars.L_q * diq * mid) <= a.u_hat else (lo, mid)
        worst = min(worst, dT * lo / (a.u_hat / a.tau0))
    return worst


def test_mtpa_slew_factor_is_the_least_torque_slew_along_mtpa():
    from tscontrol.params import mtpa_slew_factor

    # a round rotor slews as eq. (7) says; so does Table 1 (L_d < L_q) near zero current
    assert mtpa_slew_factor(DrivePars(L_d=TABLE1.L_q)) == pytest.approx(1.0, abs=1e-12)
    assert mtpa_slew_factor(TABLE1) == pytest.approx(1.0, abs=1e-3)
    for pars in (TABLE1, SALIENT, NOISY, UNCERTIFIED, DrivePars(L_d=0.002)):
        assert mtpa_slew_factor(pars) == pytest.approx(_slew_factor_by_bisection(pars, 256), rel=1e-5)
    assert mtpa_slew_factor(SALIENT) < 0.55
    # a PTC that follows MTPA in every period makes about that slew, not eq. (7)'s: a step from
    # rest to -60 % of x0_hat slews at 0.45-0.59 of eq. (7) (the resistive drop, left out of f,
    # takes some 10 % more); the torque-first PTC (the default there) makes eq. (7)'s
    from tscontrol.control.ptc import PTCConfig
    from tscontrol.sim.scenarios import run_drive_step

    a = SALIENT.abstract
    f = mtpa_slew_factor(SALIENT)
    for torque_first, lo, hi in ((False, 0.85 * f, 1.2 * f), (None, 0.95, 1.05)):
        base = ControllerConfig(ptc=PTCConfig(torque_first=torque_first))
        eq7 = dataclasses.replace(torque_mode_config(SALIENT, base=base), planning_modulation_margin=None)
        run = run_drive_step(SALIENT, -0.6 * a.x0_hat, duration=0.002, controller_config=eq7)
        k0 = int(np.argmin(np.abs(run.t)))
        rates = -np.diff(run.T_e[k0 + 2:k0 + 8]) / (a.u_hat * SALIENT.h / a.tau0)
        assert np.all(rates >= lo) and np.all(rates <= hi), (torque_first, rates)


def test_a_resistive_drop_beyond_the_voltage_is_refused_naming_r_s():
    from tscontrol.control.tuning import torque_mode_config
    from tscontrol.errors import ParameterError
    from tscontrol.sim.scenarios import check_deployable

    u_hat = TABLE1.abstract.u_hat
    weak = DrivePars(r_s=1.01 * u_hat / TABLE1.I_max)  # a valid drive (the abstract model has no r_s) ...
    for refuse in (lambda: check_deployable(weak), lambda: check_deployable(weak, ControllerConfig()),
                   lambda: torque_mode_config(weak)):  # ... that the deployed loop refuses
        with pytest.raises(ParameterError, match="r_s I_max") as exc:
            refuse()
        assert exc.value.key == "r_s"
    check_deployable(DrivePars(r_s=0.99 * u_hat / TABLE1.I_max))  # below: accepted


def test_rule7_plans_with_the_slew_the_ptc_makes_along_mtpa():
    """Rule 7 is for a PTC that follows MTPA in every period (``torque_first=False``); the default
    PTC there is torque-first and makes eq. (7)'s slew, so the plan keeps it."""
    from tscontrol.control.ptc import PTCConfig, torque_first_on
    from tscontrol.control.tuning import slew_planning_margin, torque_mode_config
    from tscontrol.params import mtpa_slew_factor
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    mtpa = ControllerConfig(ptc=PTCConfig(torque_first=False))
    cc = torque_mode_config(SALIENT, base=mtpa)
    f = mtpa_slew_factor(SALIENT.replace(I_max=SALIENT.I_max * current_margin(SALIENT, cc)))
    assert cc.planning_modulation_margin == pytest.approx(f * SALIENT.modulation_margin, rel=1e-12)
    assert default_controller_config(SALIENT, base=mtpa).planning_modulation_margin == cc.planning_modulation_margin
    assert any("rule 7" in n for n in derive_tuning(SALIENT, base=mtpa).notes)
    # the default: torque-first where MTPA slows the slew, and then no planning margin
    assert torque_first_on(SALIENT, PTCConfig()) and not torque_first_on(TABLE1, PTCConfig())
    tf = torque_mode_config(SALIENT)
    assert tf.planning_modulation_margin is None and slew_planning_margin(SALIENT, ControllerConfig()) == (None, "")
    # a margin the user set is kept; Table 1 and the drives like it keep the paper's planning voltage
    assert slew_planning_margin(SALIENT, ControllerConfig(planning_modulation_margin=0.7, ptc=mtpa.ptc)) == (None, "")
    assert default_controller_config(TABLE1).planning_modulation_margin is None
    assert all(torque_mode_config(p).planning_modulation_margin is None for p in DRIVES.values())
    # the 80 % step, timed to the band around the reference: with an MTPA PTC derived with eq. (7)'s
    # slew the PTC cannot follow the plan and the shaft swings on (14.98 ms); with rule 7 it settles
    # in 7.88 ms; the torque-first PTC on eq. (7)'s plan in 6.36 ms (settle optimum 6.19 ms)
    ref = -0.8 * deployed_reachable_range(SALIENT)[1]
    eq7 = torque_mode_config(SALIENT, base=ControllerConfig(planning_modulation_margin=SALIENT.modulation_margin,
                                                            ptc=mtpa.ptc))
    t_tf, t_new, t_old = (run_drive_step(SALIENT, ref, duration=0.03, controller_config=c).metrics()["time_to_band"]
                          for c in (tf, cc, eq7))
    assert t_new < 0.6 * t_old
    assert t_tf < 0.85 * t_new


def test_rule7_keeps_the_planning_voltage_where_its_smaller_lqr_region_would_refuse_the_drive():
    """Drive 64 of ``benchmarks/bench_drives.py`` (``L_d/L_q = 2.1``, ``f = 0.84``): planned with the
    MTPA slew its LQR region is so small that the estimation noise fills it (the noise check
    refuses the drive); with eq. (7)'s slew the drive meets every goal of the sweep, so rule 7
    keeps that, and says so."""
    from tscontrol.control.tuning import slew_planning_margin
    from tscontrol.errors import ParameterError
    from tscontrol.sim.scenarios import check_deployable

    pars = DrivePars(p=5, r_s=2.623269211592988, psi_m=0.07619462664475883, L_d=0.012309032668699206,
                     L_q=0.005828484822559732, J_m=0.006445391785138057, J_l=0.0014526212420522926,
                     c=1388.5192474151486, h=4.9567749270908686e-05, v_dc=465.9069593292519, I_max=41.03317010036195)
    from tscontrol.control.ptc import PTCConfig

    mtpa = ControllerConfig(ptc=PTCConfig(torque_first=False))  # rule 7 is for the MTPA PTC
    margin, _ = slew_planning_margin(pars, mtpa)
    assert margin == pytest.approx(0.835 * pars.modulation_margin, rel=1e-3)
    tun = derive_tuning(pars, base=mtpa)
    assert tun.config.planning_modulation_margin is None
    assert any(n.startswith("planning_modulation_margin kept") for n in tun.notes)
    check_deployable(pars)  # accepted (torque-first: eq. (7)'s slew without rule 7)
    check_deployable(pars, torque_mode_config(pars, base=mtpa))
    forced = dataclasses.replace(mtpa, planning_modulation_margin=margin)
    with pytest.raises(ParameterError, match="estimation noise fills"):
        check_deployable(pars, torque_mode_config(pars, base=forced))


#: Drive 37 of ``benchmarks/bench_drives.py`` (seed 0): a heavy load on a 77 Hz shaft
#: (``J_l/J_m`` 5.3), 4096 lines.  With the speed PI of the decay condition alone (8.98 Hz)
#: it hunted across the encoder's count edge at rest and left the LQR.
HUNTING = DrivePars(p=1, r_s=4.626257625092326, psi_m=0.40898278218745393, L_d=0.01304820482657263,
                    L_q=0.028727450486835233, J_m=0.0015593581454517874, J_l=0.008239828495870608,
                    c=305.647189782626, h=3.3668132311454284e-05, v_dc=674.1121375406224, I_max=32.55258471879679)
#: Drive 195 of the same sweep: the count edge's cycle fills more than the LQR's hand-back level
#: at any speed-PI f_n (it is the filter's and the LQR's loop through the encoder).
COARSE = DrivePars(p=3, r_s=5.7973809134950605, psi_m=0.08172344277578715, L_d=0.011808803135758538,
                   L_q=0.025486398575308218, J_m=0.003148382717381834, J_l=0.019869043720527398,
                   c=56.75618437214296, h=2.8565117932836116e-05, v_dc=501.5517179537853, I_max=30.62231499157991)


def _standstill(pars, cc):
    from tscontrol.sim.scenarios import run_speed_scenario

    run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=0.0, controller_config=cc)
    late = run.t >= 0.005
    q = 2 * math.pi / cc.kalman.encoder_lines
    theta = np.asarray(run["theta_m"])[late] / pars.p / q  # [counts] from the edge at 0
    flips = int(np.sum(np.diff(np.floor(theta)) != 0))
    return int(np.sum(run["sqtoc_mode"][late] != 5)), float(np.max(np.abs(theta))), flips / 2 / (0.05 - 0.005)


def test_the_encoder_count_edge_lowers_the_speed_pi_until_its_limit_cycle_stays_in_the_lqr():
    """Rule 4's encoder condition: the describing function's cycle is the one the loop runs
    (amplitude and frequency within a factor 1.5), it takes the state out of the LQR where it
    fills more than the hand-back level, and the derived f_n keeps it inside."""
    loose = derive_tuning(HUNTING, config=TuningConfig(encoder_cycle_max=1e9))
    tight = derive_tuning(HUNTING)
    assert tight.speed_refusal is None and tight.f_n < 0.5 * loose.f_n
    assert loose.encoder_cycle_level > 2.0 and tight.encoder_cycle_level <= 1.0
    assert tight.encoder_cycle_level == pytest.approx(encoder_cycle_level(HUNTING, tight.config))
    cycles = [c for c in encoder_limit_cycles(HUNTING, loose.config) if c.amplitude < 1.0]
    big = max(cycles, key=lambda c: c.level)
    periods, amplitude, frequency = _standstill(HUNTING, loose.config)
    assert periods > 50  # it left the LQR
    assert big.amplitude / 1.5 < amplitude < 1.5 * big.amplitude < 1.0  # hunting within one count of the edge
    assert min(c.frequency for c in cycles) / 1.5 < frequency < 1.5 * max(c.frequency for c in cycles)
    periods, amplitude, _ = _standstill(HUNTING, tight.config)
    assert periods == 0 and amplitude < 0.6 * big.amplitude


def test_an_encoder_too_coarse_for_the_lqr_refuses_speed_mode_naming_the_lines():
    t = derive_tuning(COARSE)
    assert t.f_n != t.f_n and t.encoder_cycle_level != t.encoder_cycle_level  # nan
    assert "encoder's count edge" in t.speed_refusal and "encoder_lines, now 4096" in t.speed_refusal
    finer = dataclasses.replace(ControllerConfig(), kalman=dataclasses.replace(KalmanConfig(), encoder_lines=8192))
    t2 = derive_tuning(COARSE, base=finer)
    assert t2.speed_refusal is None and t2.encoder_cycle_level <= 1.0
    with pytest.raises(InputError, match="encoder_cycle_max"):
        TuningConfig(encoder_cycle_max=0.0)


def test_the_cli_takes_the_encoder_lines_its_refusal_names(tmp_path, run_main):
    """``--encoder-lines``: the filter's and the simulated encoder's counts.  Drive 195 at 4096
    lines is refused speed mode naming the lines (exit 2, one line); at 8192 it holds the LQR
    at standstill; a count the filter cannot take is refused."""
    import json

    f = tmp_path / "d195.toml"
    COARSE.to_toml(f)
    argv = ("simulate", "speed", "--params", f, "--speed", "0", "--load-impact", "0", "--duration", "0.03",
            "--noise", "0", "--json")
    r = run_main(*argv)
    assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1
    assert "encoder of about" in r.stderr and "now 4096" in r.stderr
    r = run_main(*argv, "--encoder-lines", "8192")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["encoder_lines"] == 8192 and set(rep["modes"]) == {"5"}
    r = run_main(*argv, "--encoder-lines", "2")
    assert r.returncode == 2 and "encoder_lines" in r.stderr


#: Drive 99 of ``benchmarks/bench_drives.py`` (seed 0): an 11 Hz shaft, so the settle capture
#: holds its torque for hundreds of periods (its 30 % step's settle optimum is 459 periods).
SLOW_SHAFT = DrivePars(p=5, r_s=2.7110492843861764, psi_m=0.08805634856024817, L_d=0.0057229862185632484,
                       L_q=0.01697069533356197, J_m=0.004742537521396391, J_l=0.0019802026130846277,
                       c=7.0404405973420765, h=3.59780536951107e-05, v_dc=527.2975654602295, I_max=17.47895847457182)
#: Drive 153 of the same sweep: I_max = 1.54 A, so 0.2 I_max is only 3.6 standard deviations of
#: the three phases' summed 0.05 A noise.
SMALL_CURRENT = DrivePars(p=6, r_s=2.0701906697258274, psi_m=0.6533377457018484, L_d=0.018599493416607323,
                          L_q=0.023016239519961977, J_m=0.005613616011174048, J_l=0.022195537880535313,
                          c=18.448647295224838, h=3.635424479789537e-05, v_dc=544.5795517227153,
                          I_max=1.5378747484283788)


def _step(pars, frac, cc=None, noise=0.05, duration=None):
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    ref = -round(frac * deployed_reachable_range(pars)[1], 4)
    x0 = np.asarray(steady_state(pars.abstract, 0.0, 0.0), float)
    T_opt = None if duration else AbstractSTPM(pars).solve(x0, ref, 0.0, target="settle").T
    run = run_drive_step(pars, ref, duration=duration or 8 * T_opt, noise_std=noise, controller_config=cc)
    return run, T_opt


def test_the_torque_jitter_is_what_the_current_noise_makes_through_the_ptc():
    """``torque_jitter_std``: the true torque's scatter about the commanded one in the LQR phase
    of the Fig. 4 step on drive-avg (0.05 A) and of the slow (salient) shaft's 30 % step, within
    25 % at the operating torque; the capture's margin takes the torque limit, the largest."""
    from tscontrol.control.controller import torque_jitter_std

    for pars, frac in ((TABLE1, 7.3 / 11.304), (SLOW_SHAFT, 0.3)):
        run, _ = _step(pars, frac, duration=0.03 if pars == TABLE1 else 0.1)
        lqr = np.flatnonzero(np.asarray(run["lqr_active"]) > 0)
        lqr = lqr[lqr > lqr[0] + 50]
        ref = np.asarray(run["T_e_ref_lim"])[lqr]
        cc = default_controller_config(pars)
        pred = torque_jitter_std(pars, cc, T_e=float(np.mean(ref)))
        assert lqr.size > 300
        assert np.std(run.T_e[lqr] - ref) == pytest.approx(pred, rel=0.25), pars == TABLE1
        assert torque_jitter_std(pars, cc) >= pred
    from tscontrol.control.controller import ControllerConfig as CC
    assert torque_jitter_std(TABLE1, CC(current_noise=0.1)) == pytest.approx(2 * torque_jitter_std(TABLE1, CC()))
    assert torque_jitter_std(TABLE1, CC(current_filter_gain=0.5)) == pytest.approx(
        math.sqrt(1 / 3) * torque_jitter_std(TABLE1, CC()))


def test_the_capture_holds_its_torque_inside_the_band_by_the_torque_margin():
    """The slow shaft's 30 % step with 0.05 A noise: the capture held ``x0_ss`` plus 0.83 of the
    torque band for 1,185 periods and the noise took the torque out of it (3.58x the settle
    optimum); with the torque's margin the step settles within the sweep's 1.5x."""
    from tscontrol.control.controller import deployed_sqtoc_config, planning_pars
    from tscontrol.control.sqtoc import capture_torque_offset, settle_halfwidth, settle_margin

    cc = default_controller_config(SLOW_SHAFT)
    assert cc.current_noise == 0.05
    sq = deployed_sqtoc_config(SLOW_SHAFT, cc)
    pp = planning_pars(SLOW_SHAFT, cc)
    w0 = band_halfwidth(pp)[0]
    from tscontrol.control.controller import torque_jitter_std

    T_held = 0.3 * pp.abstract.x0_hat
    off = capture_torque_offset(pp, sq, T_held)
    s = torque_jitter_std(SLOW_SHAFT, cc, T_held)
    assert pp.abstract.sigma * off == pytest.approx(sq.capture_share * w0 - sq.margin_sigmas * s)
    assert off < settle_margin(pp, sq)[1] * settle_halfwidth(pp)  # the torque's margin binds here
    run, T_opt = _step(SLOW_SHAFT, 0.3, cc)
    assert run.metrics()["time_to_band"] <= 1.5 * T_opt
    bare = dataclasses.replace(cc, sqtoc=dataclasses.replace(sq, current_std=0.0))
    run, _ = _step(SLOW_SHAFT, 0.3, bare)
    assert run.metrics()["time_to_band"] > 3 * T_opt


def test_the_torque_margin_is_zero_on_the_abstract_plant_and_refused_where_it_leaves_no_capture():
    from tscontrol.control.controller import deployed_sqtoc_config, planning_pars
    from tscontrol.control.sqtoc import SQTOCConfig, capture_torque_offset, settle_halfwidth
    from tscontrol.errors import ParameterError

    from tscontrol.control.sqtoc import torque_gradient_table

    from tscontrol.control.sqtoc import capture_torque_min

    assert capture_torque_offset(TABLE1, SQTOCConfig()) == SQTOCConfig().capture_share * settle_halfwidth(TABLE1)
    w0 = band_halfwidth(TABLE1)[0]
    g_rest = torque_gradient_table(TABLE1)[1][0]
    with pytest.raises(ParameterError, match="torque's margin"):
        capture_torque_offset(TABLE1, SQTOCConfig(current_std=0.31 * w0 / g_rest))
    capture_torque_offset(TABLE1, SQTOCConfig(current_std=0.29 * w0 / g_rest))
    # a salient rotor: the gradient grows with the torque, and so the margin; where it leaves less
    # than 5 % of the x0 band the capture's test is off (capture_torque_min), not the whole capture
    pp = SLOW_SHAFT
    T, g = torque_gradient_table(pp)
    assert g[-1] > 1.5 * g[0] and all(b >= a for a, b in zip(g, g[1:]))
    w0 = band_halfwidth(pp)[0]
    cfg = SQTOCConfig(current_std=0.2 * w0 / g[0])  # 0.6 of the band at rest, beyond 0.9 at the limit
    assert capture_torque_offset(pp, cfg, 0.0) > capture_torque_min(pp)
    assert capture_torque_offset(pp, cfg, T[-1]) < capture_torque_min(pp)
    # a sensor too noisy for the capture: the deployed controller runs without it
    loud = ControllerConfig(current_noise=0.5)
    sq = deployed_sqtoc_config(TABLE1, loud)
    assert sq.settle_share == 0 and not sq.corner_capture
    assert deployed_sqtoc_config(TABLE1, ControllerConfig()).current_std > 0
    with pytest.raises(InputError, match="current_noise"):
        ControllerConfig(current_noise=-1.0)
    with pytest.raises(InputError, match="current_std"):
        SQTOCConfig(current_std=math.nan)


def test_rule8_raises_the_current_sum_tolerance_to_the_noise():
    """Drive 153's 80 % step took 16 safe-state periods from false current-sum faults (0.2 I_max
    is 3.6 sigma of the summed noise) and never stayed in the band; with rule 8 it takes none."""
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    sigma_sum = math.sqrt(3.0) * 0.05 / SMALL_CURRENT.I_max
    cc = torque_mode_config(SMALL_CURRENT)  # the steps run in torque mode
    assert cc.safety.current_sum_tolerance == pytest.approx(6.0 * sigma_sum)
    assert default_controller_config(TABLE1).safety.current_sum_tolerance == 0.2
    assert torque_mode_config(TABLE1.scaled(J_m=2.0)).safety.current_sum_tolerance == 0.2
    ref = -round(0.8 * deployed_reachable_range(SMALL_CURRENT)[1], 4)
    run = run_drive_step(SMALL_CURRENT, ref, duration=0.1444, noise_std=0.05, controller_config=cc)
    assert int(np.sum(np.asarray(run["safe_state"]) != 0)) == 0
    # the same measured currents against the old tolerance: samples it would have taken for faults
    i_sum = np.abs(np.asarray(run["i_a_meas"]) + np.asarray(run["i_b_meas"]) + np.asarray(run["i_c_meas"]))
    assert np.sum(i_sum > 0.2 * SMALL_CURRENT.I_max) > 0
    assert np.all(i_sum <= cc.safety.current_sum_tolerance * SMALL_CURRENT.I_max)


#: Drive 75 of the same sweep: its load estimate's noise reached the torque held at rest as 0.53 %
#: of x0_hat, and the standstill with 0.05 A of current noise peaked at 2.88 % (goal 2 %).
NOISY_LOAD = DrivePars(p=2, r_s=3.1652285551128334, psi_m=0.6766334663082797, L_d=0.006153702704382168,
                       L_q=0.004254616301715316, J_m=0.005376357091241922, J_l=0.0034567900564755477,
                       c=109.96106512642096, h=4.613851554498875e-05, v_dc=486.12051209750945,
                       I_max=11.620902876513654)


def test_rule9_holds_the_load_estimates_noise_in_the_torque_at_rest():
    """The load random walk is lowered until ``(sigma - 1) std(d_hat)`` is 0.3 % of x0_hat; drive 75's
    standstill then stays inside the 2 % goal (2.88 % before the rule).  Table 1 (0.12 %) and the
    drives below the bound keep the rate rule 3 gives them."""
    from tscontrol.control.kalman import kalman_design
    from tscontrol.sim.scenarios import run_speed_scenario

    tun = derive_tuning(NOISY_LOAD)
    cc = tun.config
    assert load_torque_noise(NOISY_LOAD, cc) == pytest.approx(0.003, rel=1e-6)
    assert tun.sigma_Tl_rate < 0.6 * tun.sigma_Tl_rate_scaled and any("rule 9" in n for n in tun.notes)
    # the figure is what the filter's covariance says: (sigma - 1) sqrt(P_ss[4, 4]) / x0_hat
    a = NOISY_LOAD.abstract
    P = kalman_design(NOISY_LOAD, cc.kalman).P_ss
    assert load_torque_noise(NOISY_LOAD, cc) == pytest.approx(abs(a.sigma - 1) * math.sqrt(P[4, 4]) / a.x0_hat)
    # without the rule: the rate of rules 2 and 3, and the loop's torque at rest beyond the goal
    off = derive_tuning(NOISY_LOAD, config=TuningConfig(rest_load_torque=1.0))
    assert load_torque_noise(NOISY_LOAD, off.config) > 0.005 and off.sigma_Tl_rate > tun.sigma_Tl_rate
    peaks = []
    for c in (cc, off.config):
        run = run_speed_scenario(NOISY_LOAD, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=0.05,
                                 controller_config=c)
        late = run.t >= 0.005
        peaks.append(float(np.abs(run.T_e[late]).max() / a.x0_hat))
    assert peaks[0] <= 0.02 < peaks[1]
    assert load_torque_noise(TABLE1, default_controller_config(TABLE1)) < 0.003
    with pytest.raises(InputError, match="rest_load_torque"):
        TuningConfig(rest_load_torque=0.0)


#: Drive 116 of the sweep: rule 9's slower load estimate leaves its speed cascade no PI.
SPEED_KEEPS_LOAD = DrivePars(p=7, r_s=3.533812814267845, psi_m=0.14427716494710655, L_d=0.011667495131774374,
                             L_q=0.006530276399839875, J_m=0.005116524466064251, J_l=0.00193968527353117,
                             c=1741.324973079569, h=0.00010846992928069484, v_dc=519.0970380311524,
                             I_max=12.71616960879226)


def test_rule9_never_costs_a_drive_its_speed_mode():
    """Where the slower load estimate of rule 9 would refuse speed mode (no PI's cascade decays
    fast enough) and the rate without it would not, the default configuration keeps that rate;
    torque mode keeps rule 9."""
    from tscontrol.control.tuning import torque_mode_config

    tun = derive_tuning(SPEED_KEEPS_LOAD)
    assert tun.speed_refusal is None and any("rule 9 not applied" in n for n in tun.notes)
    assert load_torque_noise(SPEED_KEEPS_LOAD, tun.config) > 0.003
    torque = torque_mode_config(SPEED_KEEPS_LOAD)
    assert load_torque_noise(SPEED_KEEPS_LOAD, torque) == pytest.approx(0.003, rel=1e-6)
    assert torque.kalman.sigma_Tl_rate < tun.config.kalman.sigma_Tl_rate


def test_the_torque_gradient_table_bounds_the_gradient_of_eq2_along_mtpa():
    """``torque_gradient_table``: its interpolant is nowhere below ``|grad T_e|`` at the MTPA
    currents (here by central differences of eq. (2), independent of the closed form), and little
    above it (the chords over the convex stretches and the raise: 2.1 % on the two salient drives,
    17 points, 0.4 % on Table 1, 3 points); without saliency it is ``k_t`` (and 0.1 %) everywhere."""
    from tscontrol.control.sqtoc import torque_gradient_table, torque_jitter
    from tscontrol.params import electromagnetic_torque, mtpa_currents_for_torque

    rng = np.random.default_rng(3)
    for pars in (SLOW_SHAFT, SALIENT, TABLE1):
        T, g = torque_gradient_table(pars)
        for t in rng.uniform(0.0, pars.abstract.x0_hat, 40):
            i_d, i_q = mtpa_currents_for_torque(pars, t)
            e = 1e-6
            dq = (electromagnetic_torque(pars, i_d, i_q + e) - electromagnetic_torque(pars, i_d, i_q - e)) / (2 * e)
            dd = (electromagnetic_torque(pars, i_d + e, i_q) - electromagnetic_torque(pars, i_d - e, i_q)) / (2 * e)
            true = math.hypot(dq, dd)
            got = torque_jitter(pars, 1.0, float(t))
            assert true * (1 - 1e-6) <= got <= (1.025 if pars != TABLE1 else 1.005) * true
    flat = DrivePars(L_d=DrivePars().L_q)
    assert np.allclose(torque_gradient_table(flat)[1], 1.001 * torque_constant(flat), rtol=1e-12)
    assert len(torque_gradient_table(TABLE1)[0]) == 3 and len(torque_gradient_table(SLOW_SHAFT)[0]) == 17


def test_the_vectorised_mtpa_currents_are_those_of_the_scalar_bisection():
    from tscontrol.control.sqtoc import _mtpa_currents_for_torques
    from tscontrol.params import mtpa_currents_for_torque

    for pars in (TABLE1, SLOW_SHAFT, SALIENT):
        T = np.linspace(0.0, pars.abstract.x0_hat, 33)
        i_d, i_q = _mtpa_currents_for_torques(pars, T)
        ref = np.array([mtpa_currents_for_torque(pars, t) for t in T])
        assert np.allclose(i_d, ref[:, 0], rtol=1e-14, atol=1e-12) and np.allclose(i_q, ref[:, 1], rtol=1e-14, atol=1e-12)


def test_shaft_damping_ignores_a_dead_beat_mode():
    """A closed loop with an eigenvalue at 0 (a dead-beat mode, as a drawn drive's LQR may
    give): the damping is the complex pair's, computed without a log of 0 (no warning)."""
    import warnings
    from types import SimpleNamespace

    from tscontrol.control.lqr import shaft_damping

    h, zeta, wn = 1e-4, 0.2, 2 * np.pi * 50
    s = -zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)
    lam = np.exp(s * h)
    A = np.zeros((3, 3))
    A[1:, 1:] = [[lam.real, -lam.imag], [lam.imag, lam.real]]  # eigenvalues lam, conj(lam); and 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert shaft_damping(SimpleNamespace(A_cl=A), h) == pytest.approx(zeta, rel=1e-9)


#: Drive 39 of ``benchmarks/bench_drives.py`` (seed 0): a stiff 8-pole drive whose speed PI (rule 4)
#: came out at 15.9 Hz, 1.9 times Table 1's response to the filter's speed noise.
DRIVE_39 = DrivePars(p=8, r_s=4.780460263201994, psi_m=0.6833078567626935, L_d=0.009973232305844494,
                     L_q=0.03377984755712203, J_m=0.006196285380379223, J_l=0.020440706415505955, c=5852.48701079724,
                     h=8.814915172616166e-05, v_dc=744.2449434557501, I_max=2.622095926437579)


def test_rule10_holds_the_speed_pis_noise_to_table1s_share_and_keeps_the_standstill_in_its_band():
    """Rule 10: the speed PI's proportional response to the filter's load-speed noise, over Table
    1's as it runs (1 by definition).  Drive 39's decay and encoder conditions give 15.9 Hz (1.9
    times Table 1's share): its standstill with 0.05 A of current noise peaks at 2.4 % of
    ``x0_hat`` (issue 16's goal: 2 %).  The rule lowers ``f_n`` to 8.2 Hz (the share 1.0), the
    note says so, and the standstill peaks at 1.39 %."""
    from tscontrol.control.tuning import pi_noise_share
    from tscontrol.sim.scenarios import run_speed_scenario

    assert pi_noise_share(TABLE1, ControllerConfig()) == pytest.approx(1.0, rel=1e-12)
    with_rule = derive_tuning(DRIVE_39)
    without = derive_tuning(DRIVE_39, config=TuningConfig(pi_noise_max=100.0))
    assert without.f_n == pytest.approx(15.89, abs=0.01) and pi_noise_share(DRIVE_39, without.config) > 1.8
    assert with_rule.f_n == pytest.approx(8.19, abs=0.02) and with_rule.zeta == without.zeta
    assert 0.95 < pi_noise_share(DRIVE_39, with_rule.config) <= 1.0
    assert any("rule 10" in n for n in with_rule.notes)
    peaks = {}
    for name, t in (("with", with_rule), ("without", without)):
        run = run_speed_scenario(DRIVE_39, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=0.05,
                                 controller_config=t.config)
        late = run.t >= 0.005
        peaks[name] = float(np.abs(run.T_e[late]).max() / DRIVE_39.abstract.x0_hat)
        assert np.all(run["sqtoc_mode"][late] == 5), name  # the LQR throughout
    assert peaks["with"] <= 0.02 < peaks["without"], peaks


def test_rule10_refuses_speed_mode_naming_the_noise_where_no_f_n_is_quiet_enough():
    """Where no ``f_n`` down to the search's floor brings the PI's noise share under the bound,
    speed mode is refused and the reason names the noise (here a bound no PI meets)."""
    t = derive_tuning(DRIVE_39, config=TuningConfig(pi_noise_max=1e-6))
    assert t.speed_refusal is not None and math.isnan(t.f_n)
    assert "turns the filter's load-speed noise" in t.speed_refusal and "Table 1's share" in t.speed_refusal


#: Drive 184 of ``benchmarks/bench_drives.py`` (seed 0): a salient 6-pole rotor with a small motor
#: inertia, whose speed band ``x1`` the current noise fills through the torque before the torque
#: band (``k1`` large, eq. (10)).
DRIVE_184 = DrivePars(p=6, r_s=3.170888183077898, psi_m=0.081598720550003, L_d=0.01302274119186242,
                      L_q=0.03216987751733688, J_m=0.0017698460837372134, J_l=0.0066615584985524,
                      c=413.8643516857213, h=3.716751430510307e-05, v_dc=568.3676320496585,
                      I_max=24.287543208874958)


def test_rule5_holds_the_torques_noise_in_the_speed_band_x1_too():
    """Rule 5 with ``x1 = k1 (T_e - sigma T_s)``: drive 184's torque noise (the gradient of eq. (2)
    grows to 6.4 times ``k_t`` at its torque limit) takes 0.18 of its torque band's half-width but
    0.95 of its ``x1`` band's per 0.05 A (Table 1: 0.17 and 0.03).  With the observer at ``g = 1``
    (what the rule gave from the torque band and ``k_t`` alone) its 30 % step with 0.05 A of
    current noise never stayed in the band (``x1`` out on 2 % of the last half's periods, 6.1x its
    settle optimum); with the gain derived from both bands (0.063) it settles at 1.05x."""
    from tscontrol.models.abstract import steady_state
    from tscontrol.optimal import AbstractSTPM
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    w, a = band_halfwidth(DRIVE_184), DRIVE_184.abstract
    g_max = max_torque_gradient(DRIVE_184)
    assert g_max == pytest.approx(6.41 * torque_constant(DRIVE_184), rel=0.005)
    assert a.k1 / w[1] > 5 / w[0]  # the speed band binds
    assert torque_noise_share(DRIVE_184) == pytest.approx(g_max * a.k1 / w[1], rel=1e-15)
    cc = default_controller_config(DRIVE_184)
    g = cc.current_filter_gain
    assert g == current_gain_for_noise(0.05, nominal_current_noise(DRIVE_184)) and g < 0.1
    assert any("current_filter_gain" in n and "speed band x1 binds" in n for n in derive_tuning(DRIVE_184).notes)
    assert any("current_filter_gain" in n and "torque band binds" in n for n in derive_tuning(NOISY).notes)
    # what the observer passes is Table 1's share
    assert torque_noise_share(DRIVE_184) * math.sqrt(g / (2 - g)) == pytest.approx(torque_noise_share(TABLE1),
                                                                                   rel=1e-12)
    ref = -round(0.3 * deployed_reachable_range(DRIVE_184)[1], 4)
    T_opt = AbstractSTPM(DRIVE_184).solve(np.asarray(steady_state(a, 0.0, 0.0), float), ref, 0.0, target="settle").T
    ratios = {}
    for name, c in (("derived", cc), ("g = 1", dataclasses.replace(cc, current_filter_gain=1.0))):
        run = run_drive_step(DRIVE_184, ref, duration=0.039, noise_std=0.05, controller_config=c)
        ratios[name] = run.metrics()["time_to_band"] / T_opt
    assert ratios["derived"] <= 1.1 and ratios["g = 1"] > 3.0, ratios
