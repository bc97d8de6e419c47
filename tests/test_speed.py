"""The speed PI: pole placement on 1/(J_l s), anti-windup, output within the reachable references."""

import numpy as np
import pytest

from tscontrol.control.speed import SpeedPIConfig, pi_gains, reachable_limits, speed_pi_function


def test_pole_placement_gives_the_natural_frequency(pars):
    cfg = SpeedPIConfig(f_n=8.67, zeta=0.7)
    K_p, K_i = pi_gains(pars, cfg)
    # closed loop of omega_l' = p/J_l (K_p e + K_i int e): s^2 + p K_p/J_l s + p K_i/J_l
    poles = np.roots([1.0, pars.p * K_p / pars.J_l, pars.p * K_i / pars.J_l])
    assert np.abs(poles).max() == pytest.approx(2 * np.pi * 8.67, rel=1e-12)
    assert -poles[0].real / np.abs(poles[0]) == pytest.approx(0.7, rel=1e-12)


def simulate(pars, cfg, ref, n, d=0.0, omega0=0.0):
    """PI on the rigid load omega_l' = p/J_l (T_s - d) (the inner loops ideal)."""
    f = speed_pi_function(pars, cfg)
    w, integ = omega0, 0.0
    ws, us, sats = [], [], []
    for _ in range(n):
        u, integ, sat = f(ref, w, integ, d)
        u, integ = float(u), float(integ)
        w += pars.h * pars.p / pars.J_l * (u - d)
        ws.append(w)
        us.append(u)
        sats.append(float(sat))
    return np.array(ws), np.array(us), np.array(sats)


def test_small_step_is_linear_with_the_designed_bandwidth(pars):
    cfg = SpeedPIConfig(zeta=1.0)
    ws, us, sats = simulate(pars, cfg, 10.0, 4000)
    assert sats.max() == 0
    w_n = 2 * np.pi * cfg.f_n
    t = np.arange(1, 4001) * pars.h
    # step response of the PI loop with a double pole at -w_n: 1 - e^{-wt} (1 - w t) (zero at -w_n/2)
    ideal = 10.0 * (1 - np.exp(-w_n * t) * (1 - w_n * t))
    assert np.abs(ws - ideal).max() < 0.05


def test_anti_windup_and_output_limit(pars):
    """Start-up to 2 pi 50 rad/s: the output saturates at the reachable T_s; without windup
    the overshoot stays small."""
    cfg = SpeedPIConfig()
    ref = 2 * np.pi * 50
    ws, us, sats = simulate(pars, cfg, ref, 20000, d=1.0)
    lo, hi = reachable_limits(pars, 1.0, cfg.margin)
    assert us.max() <= hi + 1e-12 and us.min() >= lo - 1e-12
    assert us[0] == pytest.approx(hi)
    assert sats[0] == 1 and sats[-1] == 0
    assert ws.max() < ref * 1.08  # a wound-up integrator would overshoot by far more
    assert ws[-1] == pytest.approx(ref, abs=0.5)
    assert us[-1] == pytest.approx(1.0, abs=0.01)  # the integrator holds the load


@pytest.mark.parametrize("d", [-8.0, 0.0, 5.0])
def test_output_always_reachable(pars, d):
    f = speed_pi_function(pars)
    lo, hi = reachable_limits(pars, d, SpeedPIConfig().margin)
    for ref, w, integ in [(1e6, 0.0, 0.0), (-1e6, 0.0, 1e3), (0.0, 0.0, -1e3), (100.0, 90.0, 0.0)]:
        u = float(f(ref, w, integ, d)[0])
        assert lo - 1e-12 <= u <= hi + 1e-12
        a = pars.abstract
        assert abs(a.sigma * u - (a.sigma - 1) * d) <= a.x0_hat + 1e-9
