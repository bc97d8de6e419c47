import json
import math

import pytest

from tscontrol import DrivePars, ParameterError, UnreachableReferenceError
from tscontrol.params import mtpa_currents, mtpa_torque


def test_table1_derived_quantities_against_hand_values(pars):
    a = pars.abstract
    assert a.omega_c == pytest.approx(330.76, abs=0.01)
    assert a.f_c == pytest.approx(52.64, abs=0.01)
    assert a.sigma == pytest.approx(1 + 3.265 / 8.815)
    assert a.k1 == pytest.approx(3 / (3.265e-3 * a.omega_c))
    assert a.tau0 == pytest.approx(2 * 11.1e-3 / (3 * 3 * 0.226))
    assert a.k_u == pytest.approx(3 * 9 * 0.226 / (2 * 11.1e-3 * 3.265e-3 * a.omega_c))
    assert a.tau3 == pytest.approx(3 / 260.657)
    assert a.k_d == pytest.approx(3 / 8.815e-3)
    assert a.k_u == pytest.approx(a.k1 / a.tau0)  # consistency of eqs. (10), (12)
    assert a.k1 * a.sigma / a.tau3 == pytest.approx(a.omega_c)  # makes eq. (11) exact


def test_documented_assumptions_pinned(pars):
    """The values the paper leaves out (README, 'Parameters the paper leaves out')."""
    assert pars.v_dc == 560.0
    assert pars.modulation_margin == 0.9
    assert pars.I_max == 15.0
    assert pars.b_s == 0.0
    a = pars.abstract
    assert a.u_hat == pytest.approx(0.9 * math.sqrt(3) / 3 * 560.0)
    assert a.x0_hat == pytest.approx(15.49, abs=0.01)
    assert a.r == pytest.approx(a.k_u * a.u_hat / a.omega_c)


def test_mtpa_point_satisfies_eq48_and_maximises_torque(pars):
    i_d, i_q = mtpa_currents(pars, pars.I_max)
    assert math.hypot(i_d, i_q) == pytest.approx(pars.I_max)
    e_d = i_d + (pars.L_d - pars.L_q) / pars.psi_m * (i_d**2 - i_q**2)
    assert abs(e_d) < 1e-9
    T = mtpa_torque(pars, pars.I_max)
    for delta in (-0.05, 0.05):  # any other angle on the circle gives less torque
        ang = math.atan2(i_q, i_d) + delta
        i_d2, i_q2 = pars.I_max * math.cos(ang), pars.I_max * math.sin(ang)
        assert 1.5 * pars.p * (pars.psi_m * i_q2 + (pars.L_d - pars.L_q) * i_d2 * i_q2) < T
    # non-salient machine: i_d = 0
    p2 = pars.replace(L_d=pars.L_q)
    assert mtpa_currents(p2, 10.0) == pytest.approx((0.0, 10.0))


def test_toml_round_trip(tmp_path, pars):
    p2 = pars.replace(J_m=4e-3, v_dc=600.0)
    f = tmp_path / "p.toml"
    p2.to_toml(f)
    assert DrivePars.from_toml(f) == p2
    (tmp_path / "flat.toml").write_text("J_l = 0.01\np = 2\n")
    p3 = DrivePars.from_toml(tmp_path / "flat.toml")
    assert p3.J_l == 0.01 and p3.p == 2 and p3.J_m == pars.J_m


@pytest.mark.parametrize(
    "text, key",
    [
        ("J_m = -1.0", "J_m"),
        ("J_l = 0.0", "J_l"),
        ("L_d = 0.0", "L_d"),
        ("L_q = -0.01", "L_q"),
        ("c = 0.0", "c"),
        ("h = 0.0", "h"),
        ("h = 0.01", "h"),  # longer than half a resonance period
        ("psi_m = nan", "psi_m"),
        ("v_dc = inf", "v_dc"),
        ("I_max = 1e-9", "I_max"),
        ("I_max = 0.0", "I_max"),
        ("modulation_margin = 1.5", "modulation_margin"),
        ("p = 2.5", "p"),
        ("r_s = -1.0", "r_s"),
        ("b_s = -0.1", "b_s"),
        ('J_m = "big"', "J_m"),
        ("stiffness = 3.0", "stiffness"),
    ],
)
def test_bad_parameters_name_key_and_value(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ParameterError) as exc:
        DrivePars.from_toml(f)
    assert exc.value.key == key
    assert key in str(exc.value)


def test_malformed_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("J_m = = 3\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        DrivePars.from_toml(f)


def test_reachability_check(pars):
    a = pars.abstract
    lo, hi = a.reachable_range(d=2.0)
    assert a.sigma * hi - (a.sigma - 1) * 2.0 == pytest.approx(a.x0_hat)
    assert a.sigma * lo - (a.sigma - 1) * 2.0 == pytest.approx(-a.x0_hat)
    a.check_reachable(hi, 2.0)
    a.check_reachable(-7.3, 0.0)
    with pytest.raises(UnreachableReferenceError) as exc:
        a.check_reachable(hi + 0.01, 2.0)
    assert exc.value.x3_max == pytest.approx(hi)
    assert f"{hi:.4g}" in str(exc.value)
    with pytest.raises(ValueError):
        a.check_reachable(float("nan"), 0.0)


def test_derived_quantities_computed_once():
    """A changed parameter propagates to every derived quantity (no stale copy)."""
    p = DrivePars().scaled(J_m=2.0)
    assert p.abstract.omega_c == pytest.approx(math.sqrt(p.c * (p.J_m + p.J_l) / (p.J_m * p.J_l)))
    assert json.loads(json.dumps(p.abstract.to_dict()))["sigma"] == pytest.approx(1 + p.J_m / p.J_l)


@pytest.mark.parametrize(
    "changes, key, reason",
    [
        ({"J_m": 1e300}, "J_m", "plausible range"),
        ({"J_l": 1e-9}, "J_l", "plausible range"),
        ({"c": 1e12}, "c", "plausible range"),
        ({"psi_m": 50.0}, "psi_m", "plausible range"),
        ({"L_d": 8.4, "L_q": 11.1}, "L_d", "plausible range"),  # mH entered as H
        ({"h": 0.005}, "h", "plausible range"),
        ({"p": 200}, "p", "plausible range"),
        ({"J_l": 2e-5}, "J_l", "ratio J_l/J_m"),
        ({"L_q": 0.1}, "L_q", "ratio L_q/L_d"),
        ({"I_max": 0.5}, "I_max", "negligible"),
    ],
)
def test_implausible_drives_refused_naming_why(changes, key, reason):
    with pytest.raises(ParameterError) as exc:
        DrivePars(**changes)
    assert exc.value.key == key
    assert reason in str(exc.value)


def test_resonance_too_close_to_the_sampling_rate_refused():
    # 8 samples per resonance period are needed: c raised until the period is 7.5 h
    base = DrivePars()
    w = 2 * math.pi / (7.5 * base.h)
    c = w**2 * base.J_m * base.J_l / (base.J_m + base.J_l)
    with pytest.raises(ParameterError, match="spans only 7.5 sampling periods") as exc:
        base.replace(c=c)
    assert exc.value.key == "h"
    base.replace(c=c * (7.5 / 8.5) ** 2)  # 8.5 samples: accepted


def test_table1_passes_every_plausibility_bound_with_room(pars):
    from tscontrol.params import MIN_RESONANCE_SAMPLES, MIN_TORQUE_SLEW_PERIODS

    a = pars.abstract
    assert 2 * math.pi / (a.omega_c * a.h) > 50 * MIN_RESONANCE_SAMPLES
    assert a.x0_hat / (a.u_hat * a.h / a.tau0) > 6 * MIN_TORQUE_SLEW_PERIODS
