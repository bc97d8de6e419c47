"""The modulated FS-PTC with MTPA, section 4.4 (eqs. (47)-(48))."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tscontrol.control.ptc import PTCConfig, ptc_function
from tscontrol.models import inverter_model
from tscontrol.params import mtpa_torque
from tscontrol.sim.plants import DrivePlant, PlantConfig


@pytest.fixture(scope="module")
def ptc(pars):
    return ptc_function(pars)


@pytest.fixture(scope="module")
def plant(pars):
    return DrivePlant(pars, PlantConfig("avg", substeps=2))


def torque(pars, x):
    return 1.5 * pars.p * (pars.psi_m * x[1] + (pars.L_d - pars.L_q) * x[0] * x[1])


def run(pars, ptc, plant, x, T_ref, n, duty_loaded=(0.5, 0.5, 0.5), T_l=0.0):
    """PTC on the average plant with the one-period computation delay; exact state feedback."""
    duty_loaded = np.asarray(duty_loaded, float)
    xs, outs = [x.copy()], []
    for k in range(n):
        Tr = T_ref[k] if np.ndim(T_ref) else T_ref
        r = ptc(i_dq=x[:2], omega_m=x[2], theta_m=x[3], duty_prev=duty_loaded, T_e_ref=Tr, v_dc=560.0)
        outs.append({k_: np.asarray(v).ravel() for k_, v in r.items()})
        x = np.asarray(plant.step(x, duty_loaded, 560.0, T_l, plant.pp)[0]).ravel()
        duty_loaded = outs[-1]["duty"]
        xs.append(x)
    return np.array(xs), outs


@pytest.mark.parametrize("T_from,T_to,omega", [(0.0, 1.0, 0.0), (3.0, 3.8, 300.0), (-5.0, -5.8, -300.0), (8.0, 7.0, 150.0), (0.0, -1.2, 0.0)])
def test_reachable_torque_step_in_one_period(pars, ptc, plant, T_from, T_to, omega):
    """A step the scaled hexagon can make in one period (at rest u_hat h / tau0 = 1.22 Nm; less
    against the back-EMF) is reached at the end of the first period in which the new duty
    cycles act (two periods after the measurement: computation delay)."""
    from tscontrol.params import mtpa_currents_for_torque

    i_d, i_q = mtpa_currents_for_torque(pars, T_from)
    x0 = np.array([i_d, i_q, omega, 0.4, 0.0, omega])
    # settle on T_from with the delay in place, then step
    xs, outs = run(pars, ptc, plant, x0, T_from, 20)
    x = xs[-1]
    assert torque(pars, x) == pytest.approx(T_from, abs=5e-3)
    xs2, outs2 = run(pars, ptc, plant, x, T_to, 2, duty_loaded=outs[-1]["duty"])
    assert torque(pars, xs2[2]) == pytest.approx(T_to, abs=0.01)
    # the hexagon in the e_T e_d plane is a linearisation (section 4.4): a few mNm of error
    assert outs2[0]["T_e_pred"][0] == pytest.approx(T_to, abs=5e-3)
    assert outs2[0]["lambda"][0] == pytest.approx(1.0)


def test_large_step_uses_the_hexagon_boundary(pars, ptc, plant):
    """An unreachable one-period step: the voltage sits on the (scaled) hexagon's boundary."""
    x0 = np.zeros(6)
    xs, outs = run(pars, ptc, plant, x0, 10.0, 3)
    o = outs[1]
    assert o["lambda"][0] < 1.0
    v = o["v_ab"]
    margin = float(inverter_model().hexagon_margin(v / pars.modulation_margin, 560.0))
    assert margin == pytest.approx(0.0, abs=1e-6)
    slew = pars.abstract.u_hat * pars.h / pars.abstract.tau0
    assert torque(pars, xs[3]) == pytest.approx(2 * slew, rel=0.05)  # two periods of maximum slew


def test_mtpa_condition_in_steady_state(pars, ptc, plant):
    """Eq. (48) holds in steady state: e_d ~ 0, i_d < 0 and |i_s| is the MTPA amplitude."""
    from tscontrol.params import mtpa_currents_for_torque

    for T_ref, omega in ((8.0, 0.0), (-12.0, 250.0), (14.0, -300.0)):
        x0 = np.array([0.0, 0.0, omega, 0.0, 0.0, omega])
        xs, outs = run(pars, ptc, plant, x0, T_ref, 150)
        x = xs[-1]
        i_d, i_q = x[0], x[1]
        e_d = i_d + (pars.L_d - pars.L_q) / pars.psi_m * (i_d**2 - i_q**2)
        assert abs(e_d) < 0.01
        assert torque(pars, x) == pytest.approx(T_ref, abs=0.01)
        i_d_ref, i_q_ref = mtpa_currents_for_torque(pars, T_ref)
        assert i_d == pytest.approx(i_d_ref, abs=0.02) and i_d < 0
        assert np.hypot(i_d, i_q) == pytest.approx(np.hypot(i_d_ref, i_q_ref), abs=0.02)


def test_torque_limited_and_currents_within_I_max(pars, ptc, plant):
    """A reference beyond the limit is clipped to x0_hat (MTPA torque at I_max) and the current,
    reversing from -x0_hat to +x0_hat at speed, never leaves the I_max disc."""
    x0 = np.array([0.0, 0.0, 300.0, 0.0, 0.0, 300.0])
    T_ref = np.r_[np.full(120, -40.0), np.full(120, 40.0), np.full(60, -40.0)]
    xs, outs = run(pars, ptc, plant, x0, T_ref, len(T_ref))
    i_s = np.hypot(xs[:, 0], xs[:, 1])
    assert i_s.max() <= pars.I_max * (1 + 1e-4)
    assert torque(pars, xs[115]) == pytest.approx(-pars.abstract.x0_hat, abs=0.02)
    assert torque(pars, xs[235]) == pytest.approx(pars.abstract.x0_hat, abs=0.02)
    assert outs[10]["T_e_ref_lim"][0] == pytest.approx(-mtpa_torque(pars, pars.I_max))


def test_over_current_is_pulled_back(pars, ptc, plant):
    """A measured current beyond I_max: the PTC steers it back onto the I_max circle."""
    x = np.array([-5.0, 20.0, 0.0, 0.0, 0.0, 0.0])
    xs, outs = run(pars, ptc, plant, x, 15.0, 6)
    assert outs[0]["current_limited"][0] == 1.0
    assert np.hypot(*xs[-1][:2]) <= pars.I_max * (1 + 1e-3)


def test_the_current_limit_acts_exactly_beyond_I_lim(pars, ptc):
    """Over 20,000 random operating points: a prediction the limit left alone lies in the
    I_lim disc, and a limited one lies on its circle (or beyond it, approached, when the
    circle cannot be reached in one period): the limit acts exactly at I_lim."""
    rng = np.random.default_rng(3)
    n = 20_000
    out = ptc.map(n)(
        rng.uniform(-15, 15, (2, n)), rng.uniform(-500, 500, n), rng.uniform(-10, 10, n),
        rng.uniform(0.2, 0.8, (3, n)), rng.uniform(-20, 20, n), rng.uniform(400, 700, n),
    )
    o = dict(zip(ptc.name_out(), out))
    i_s = np.hypot(*np.asarray(o["i_dq_pred"]))
    limited = np.asarray(o["current_limited"]).ravel() == 1.0
    assert 0.05 < limited.mean() < 0.5  # measured 0.118: the branch runs
    assert i_s[~limited].max() <= pars.I_max * (1 + 1e-9)
    assert i_s[limited].min() >= pars.I_max * (1 - 1e-9)


finite = st.floats(-1e9, 1e9, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    i_dq=st.tuples(finite, finite), omega=finite, theta=finite,
    duty=st.tuples(finite, finite, finite), T_ref=finite, v_dc=finite,
)
def test_duty_cycles_in_unit_interval_for_any_finite_input(ptc, i_dq, omega, theta, duty, T_ref, v_dc):
    r = ptc(i_dq=i_dq, omega_m=omega, theta_m=theta, duty_prev=duty, T_e_ref=T_ref, v_dc=v_dc)
    d = np.asarray(r["duty"]).ravel()
    assert np.all(d >= 0.0) and np.all(d <= 1.0)
    for v in r.values():
        assert np.all(np.isfinite(np.asarray(v)))


@settings(max_examples=200, deadline=None)
@given(
    i_d=st.floats(-15, 15), i_q=st.floats(-15, 15), omega=st.floats(-500, 500), theta=st.floats(-10, 10),
    T_ref=st.floats(-20, 20), v_dc=st.floats(400, 700),
)
def test_voltage_always_inside_the_scaled_hexagon(pars, ptc, i_d, i_q, omega, theta, T_ref, v_dc):
    r = ptc(i_dq=[i_d, i_q], omega_m=omega, theta_m=theta, duty_prev=[0.5, 0.5, 0.5], T_e_ref=T_ref, v_dc=v_dc)
    v = np.asarray(r["v_ab"]).ravel()
    assert float(inverter_model().hexagon_margin(v / pars.modulation_margin, v_dc)) >= -1e-9
    assert int(r["sector"]) in range(1, 7)
    d = np.asarray(r["duty"]).ravel()
    assert d.max() - d.min() <= pars.modulation_margin + 1e-9  # zero vectors last >= 10 % of h


def test_config_changes_the_limit(pars):
    f = ptc_function(pars, PTCConfig(I_lim_fraction=0.5))
    r = f(i_dq=[0, 0], omega_m=0, theta_m=0, duty_prev=[0.5] * 3, T_e_ref=100.0, v_dc=560.0)
    assert float(r["T_e_ref_lim"]) == pytest.approx(mtpa_torque(pars, 7.5))


@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_affine_prediction_equals_the_rk4_stages(pars, substeps):
    """The RK4 step multiplied out as polynomials in the speed times rotations
    (``rk4_coefficients``, ``affine_prediction``) is the four-stage ``predict_currents`` to
    rounding, for any voltage, speed, angle and current."""
    import casadi as ca

    from tscontrol.control.ptc import affine_prediction, predict_currents, rk4_coefficients, rotor_angles

    i, om, th, v = ca.SX.sym("i", 2), ca.SX.sym("om"), ca.SX.sym("th"), ca.SX.sym("v", 2)
    n, h = substeps, pars.h
    ang = rotor_angles(th, om, h / n / 2, 2 * n + 1)
    i0, M = affine_prediction(rk4_coefficients(pars, om, h / n), i, ang, n)
    new = ca.vertcat(*[i0[r] + M[r][0] * v[0] + M[r][1] * v[1] for r in range(2)])
    f = ca.Function("f", [i, om, th, v], [predict_currents(pars, i, om, th, v, h, n, ang), new])
    rng = np.random.default_rng(7)
    for _ in range(500):
        args = [rng.normal(0, 20, 2), rng.normal(0, 3000), rng.uniform(-4, 4), rng.normal(0, 400, 2)]
        ref, got = (np.asarray(x).ravel() for x in f(*args))
        assert np.max(np.abs(got - ref)) <= 1e-13 * max(1.0, np.max(np.abs(ref)))


# ---------------------------------------------------------------- the one-period torque error

#: Drive 80 of ``benchmarks/bench_drives.py`` (seed 0): one period's voltage moves the d current by
#: 12 A (I_max 3.2 A) on a saliency L_q/L_d = 7.7; its deployed steps never settled.
DRIVE_80 = dict(p=7, r_s=5.622398244297016, psi_m=0.2044970007614485, L_d=0.0029511541096597415,
                L_q=0.02263823823088906, J_m=0.005841585065937081, J_l=0.010009930161874962,
                c=257.40384371147866, h=0.00010937843494440269, v_dc=547.8111362239258, I_max=3.2248486136803844)


def test_torque_step_error_is_tiny_on_table_1(pars):
    from tscontrol.control.ptc import torque_step_error
    from tscontrol.targets import band_halfwidth

    assert torque_step_error(pars) < 0.01 * band_halfwidth(pars)[0]  # measured 0.002


def test_a_ptc_that_misses_its_own_step_is_refused_naming_why():
    """On drive 80 the PTC reports a torque step from rest reached in one period (lambda = 1) and
    predicts a torque more than the torque band's half-width away from it, although a voltage in
    its hexagon reaches that torque exactly (a grid search on the same affine prediction): the
    interpolation fails, not the reach.  The deployed loop refuses the drive with the reason."""
    from tscontrol.control.ptc import STEP_ERROR_ANGLES, STEP_ERROR_REFERENCES, torque_step_error
    from tscontrol.errors import ParameterError
    from tscontrol.params import DrivePars
    from tscontrol.sim.scenarios import check_deployable, run_drive_step
    from tscontrol.targets import band_halfwidth

    p = DrivePars(**DRIVE_80)
    hw0 = band_halfwidth(p)[0]
    err = torque_step_error(p)
    assert err > hw0  # measured 1.18 half-widths
    f = ptc_function(p)
    x0_hat = p.abstract.x0_hat
    worst = None
    for theta in STEP_ERROR_ANGLES:
        for frac in STEP_ERROR_REFERENCES:
            o = f(i_dq=[0.0, 0.0], omega_m=0.0, theta_m=theta, duty_prev=[0.5, 0.5, 0.5], T_e_ref=frac * x0_hat,
                  v_dc=p.v_dc)
            miss = abs(float(o["T_e_pred"]) - frac * x0_hat)
            if float(o["lambda"]) == 1.0 and float(o["current_limited"]) == 0.0 and miss == pytest.approx(err):
                worst = (theta, frac)
    assert worst is not None
    theta, frac = worst
    # the prediction is affine in the voltage: i(v) = i(0) + M v; a grid over the PTC's hexagon
    i_zero = np.asarray(f(i_dq=[0.0, 0.0], omega_m=0.0, theta_m=theta, duty_prev=[0.5, 0.5, 0.5],
                          T_e_ref=frac * x0_hat, v_dc=p.v_dc)["i_dq_next"]).ravel()
    assert np.allclose(i_zero, 0.0, atol=1e-12)  # from rest with the zero mean voltage loaded
    from tscontrol.control.ptc import affine_prediction, rk4_coefficients, rotor_angles
    from tscontrol.models.drive import torque_expr
    import casadi as ca

    rk = rk4_coefficients(p, 0.0, p.h)
    angles = rotor_angles(theta, 0.0, p.h / 2, 5)
    i0, Ml = affine_prediction(rk, ca.DM([0.0, 0.0]), angles[2:], 1)
    i0 = np.array([float(v) for v in i0])
    M = np.array([[float(Ml[0][0]), float(Ml[0][1])], [float(Ml[1][0]), float(Ml[1][1])]])
    w = 2.0 / 3.0 * p.modulation_margin * p.v_dc
    g = np.linspace(-w, w, 801)
    va, vb = np.meshgrid(g, g)
    inside = (np.abs(vb) <= np.sqrt(3) / 2 * w) & (np.abs(np.sqrt(3) * va) + np.abs(vb) <= np.sqrt(3) * w)
    i_d = i0[0] + M[0, 0] * va + M[0, 1] * vb
    i_q = i0[1] + M[1, 0] * va + M[1, 1] * vb
    T = np.array(torque_expr(p, i_d, i_q))
    ok = inside & (np.hypot(i_d, i_q) <= p.I_max)
    assert np.min(np.abs(T[ok] - frac * x0_hat)) < 0.05 * hw0
    with pytest.raises(ParameterError, match="PTC misses a torque step from rest"):
        check_deployable(p)
    with pytest.raises(ParameterError, match="quadratic terms of the torque"):
        run_drive_step(p, -0.3 * x0_hat, duration=0.001)


def test_cli_codegen_refuses_a_drive_whose_ptc_misses_its_step(tmp_path, capsys):
    """`tscontrol codegen --params` runs the deployed loop's checks: drive 80 gets exit 2 and one
    line naming why, and no files."""
    from tscontrol.cli import main
    from tscontrol.params import DrivePars

    pfile = tmp_path / "drive80.toml"
    DrivePars(**DRIVE_80).to_toml(pfile)
    out = tmp_path / "c"
    assert main(["codegen", "--params", str(pfile), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "PTC misses a torque step from rest" in err[0]
    assert not out.exists() or not any(out.iterdir())


#: Drive 104 of ``benchmarks/bench_drives.py`` (seed 0): strongly salient (``L_d/L_q = 0.19``) with a
#: small flux, so the vertex of eq. (48)'s parabola lies at 2.3 A against ``I_max`` 9.3 A.
TRAPPED = dict(p=4, psi_m=0.09636723998476285, L_d=0.004825431918551939, L_q=0.026026450533763946,
               r_s=1.4619114148846906, v_dc=353.5222600223694, I_max=9.305638514016229, h=8.166782860196687e-05,
               J_m=0.0031434657066178938, J_l=0.012675754379645092, c=55.07823850120527)


@pytest.mark.parametrize("L_d", [0.004, 0.045])  # L_d < L_q (kap < 0) and L_d > L_q (kap > 0)
def test_guarded_mtpa_residual_has_one_zero_the_mtpa_branch(L_d):
    import casadi as ca

    from tscontrol.control.ptc import guarded_mtpa_residual, mtpa_residual, mtpa_vertex
    from tscontrol.params import DrivePars, mtpa_currents

    pars = DrivePars(L_d=L_d)
    v = mtpa_vertex(pars)
    i_d, i_q = ca.SX.sym("i_d"), ca.SX.sym("i_q")
    g = ca.Function("g", [i_d, i_q], [guarded_mtpa_residual(pars, mtpa_residual(pars, i_d, i_q), i_d, i_q)])
    e = ca.Function("e", [i_d, i_q], [mtpa_residual(pars, i_d, i_q)])
    for I in (2.0, 8.0, 15.0):
        d_mtpa, q_mtpa = mtpa_currents(pars, I)
        ids = np.linspace(v - 60.0, v + 60.0, 2401)
        vals = np.asarray(g(ids, q_mtpa)).ravel()
        assert np.all(np.diff(vals) > 0)  # monotone in i_d: one zero
        k = np.flatnonzero(np.diff(np.sign(vals)))
        assert k.size == 1 and abs(ids[k[0]] - d_mtpa) < 0.06  # ... the MTPA current
        raw = np.asarray(e(ids, q_mtpa)).ravel()
        assert np.sum(np.diff(np.sign(raw)) != 0) == 2  # eq. (48) has two
        side = (1.0 + 2.0 * (pars.L_d - pars.L_q) / pars.psi_m * ids) >= 0
        assert np.array_equal(vals[side], raw[side])  # unchanged on the MTPA side
        assert float(g(v, q_mtpa)) == pytest.approx(float(e(v, q_mtpa)), abs=1e-12)  # continuous


def test_the_guard_frees_the_torque_of_a_strongly_salient_drive():
    """Drive 104: without the guard its 30 % step ends with the current on eq. (48)'s second branch
    (i_d beyond the vertex, where the torque constant vanishes) and the torque stuck far from its
    reference, never in the band; with it the current stays on the MTPA side and the step reaches
    the band in 124 periods."""
    import dataclasses

    from tscontrol.control.ptc import mtpa_guard_needed, mtpa_vertex
    from tscontrol.control.tuning import torque_mode_config
    from tscontrol.params import DrivePars
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    pars = DrivePars(**TRAPPED)
    cc = torque_mode_config(pars)
    assert mtpa_guard_needed(pars, cc.ptc) and not mtpa_guard_needed(DrivePars(), cc.ptc)
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    runs = {g: run_drive_step(pars, ref, duration=0.03, noise_std=0.0, controller_config=dataclasses.replace(
        cc, ptc=dataclasses.replace(cc.ptc, mtpa_guard=g))) for g in (False, True)}
    v = mtpa_vertex(pars)
    assert runs[False]["i_d"].max() > 1.5 * v and runs[True]["i_d"].max() < v
    t = {g: r.metrics()["time_to_band"] for g, r in runs.items()}  # the band around the reference
    assert t[True] < t[False] / 2


def test_the_guarded_ptc_generates_strict_c(tmp_path):
    """`tscontrol codegen --check` on the drive with the guard: the C compiles warning-free under the
    strict flags and holds the guard (it differs from the C built without it)."""
    import dataclasses
    import shutil

    from tscontrol.cli import main
    from tscontrol.codegen import generate_controller
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.params import DrivePars

    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("needs gcc and make (apt-get install gcc make)")
    pars = DrivePars(**TRAPPED)
    pfile = tmp_path / "trapped.toml"
    pars.to_toml(pfile)
    assert main(["codegen", "--params", str(pfile), "--out", str(tmp_path / "cli"), "--check"]) == 0
    cc = default_controller_config(pars)
    plain = generate_controller(pars, tmp_path / "plain", controller_config=dataclasses.replace(
        cc, ptc=dataclasses.replace(cc.ptc, mtpa_guard=False)))
    src = {d: (tmp_path / d / "tscontrol_casadi.c").read_text() for d in ("cli", "plain")}
    assert plain is not None and src["cli"] != src["plain"]


#: Drive 156 of `benchmarks/bench_drives.py` (seed 0): L_q/L_d = 6.6 and one period's voltage
#: moves i_d by about 10 A, across the MTPA vertex (+1.9 A) and the current (+3.8 A) where the
#: torque constant psi_m + (L_d - L_q) i_d changes sign.
FOLDED = dict(p=1, r_s=0.9122643773228795, psi_m=0.09408438918131602, L_d=0.0043379989297476,
              L_q=0.02882520308074579, J_m=0.0017244737248042134, J_l=0.0008436413998923493,
              c=9.696751625367588, h=0.00010310633599451495, v_dc=754.2476382995808, modulation_margin=0.9,
              I_max=42.77363585771178)


def test_where_no_sector_holds_the_ray_the_linearised_deadbeat_moves_the_torque():
    """A period of drive 156's 30 % step: the e-plane image of the hexagon folds and no sector
    holds the ray to the origin.  The zero vector (applied before) would leave the torque where it
    is, 0.23 Nm short of its reference; the linearised deadbeat's voltage, scaled into the hexagon,
    takes the predicted torque to within 0.02 Nm of it."""
    from tscontrol.control.tuning import torque_mode_config
    from tscontrol.models.inverter import hexagon_projection
    from tscontrol.params import DrivePars

    pars = DrivePars(**FOLDED)
    f = ptc_function(pars, torque_mode_config(pars).ptc)
    T_ref = -0.924529
    r = {k: np.asarray(v).ravel() for k, v in f(
        i_dq=[-0.773988, -3.033945], omega_m=-0.045909, theta_m=-3.2e-05,
        duty_prev=[0.411291, 0.428948, 0.588709], T_e_ref=T_ref, v_dc=pars.v_dc).items()}
    assert r["sector"][0] == 0
    assert abs(r["T_e_next"][0] - T_ref) > 0.2  # where the zero vector would leave it
    assert abs(r["T_e_pred"][0] - T_ref) < 0.02
    assert float(hexagon_projection(r["v_ab"])) <= pars.modulation_margin * pars.v_dc / np.sqrt(3) * (1 + 1e-12)
    assert 0.0 < r["lambda"][0] <= 1.0


def test_the_folded_drives_step_reaches_the_band_near_its_settle_optimum():
    """Drive 156's 30 % step (no current noise): with the zero vector where no sector held the ray
    the torque stayed about 0.2 Nm short of its reference for 180 periods, and the step took 2.24x
    its settle optimum; with the linearised deadbeat it takes at most 1.15x, and no sector is missing
    for more than two periods."""
    from tscontrol.optimal.stpm import AbstractSTPM
    from tscontrol.params import DrivePars
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    pars = DrivePars(**FOLDED)
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    T_opt = AbstractSTPM(pars).solve(np.zeros(4), ref, 0.0, target="settle").T
    run = run_drive_step(pars, ref, duration=0.06, noise_std=0.0)
    assert np.sum(run["sector"][1:] == 0) <= 2
    assert run.metrics()["time_to_band"] < 1.15 * T_opt


def _torque_first(A, P0, r_in, w, disc=None):
    import casadi as ca

    from tscontrol.control.ptc import torque_first_voltage

    a, p = ca.SX.sym("a", 2, 2), ca.SX.sym("p", 2)
    d = None if disc is None else (ca.DM(disc[0]), ca.DM(disc[1]), disc[2])
    v, reached = torque_first_voltage([[a[0, 0], a[0, 1]], [a[1, 0], a[1, 1]]], [p[0], p[1]], r_in, w, disc=d)
    f = ca.Function("tf", [a, p], [v, reached])
    v, reached = f(np.asarray(A, float), np.asarray(P0, float))
    return np.asarray(v, float).ravel(), bool(float(reached))


@pytest.mark.parametrize("A,P0", [([[-0.02, -0.15], [0.01, -0.003]], [0.8, 2.0]),
                                  ([[0.004, -0.09], [0.03, 0.002]], [-1.1, -0.4]),
                                  ([[-0.05, 0.01], [-0.002, 0.04]], [0.3, 25.0])])
def test_torque_first_zeroes_the_torque_error_and_then_the_least_mtpa_error(A, P0):
    """Where the line e_T = 0 crosses the hexagon: the voltage lies on it and in the hexagon, and no
    point of the chord has a smaller |e_d| (a scan of the chord)."""
    from tscontrol.models.inverter import hexagon_projection

    r_in = 300.0
    w = 2.0 * r_in / np.sqrt(3.0)
    v, reached = _torque_first(A, P0, r_in, w)
    A, P0 = np.asarray(A), np.asarray(P0)
    assert reached
    assert abs(P0[0] + A[0] @ v) < 1e-9 * (1 + abs(P0[0]))
    assert float(hexagon_projection(v)) <= r_in * (1 + 1e-12)
    vp = -P0[0] * A[0] / (A[0] @ A[0])
    dn = np.array([-A[0, 1], A[0, 0]])
    chord = [vp + t * dn for t in np.linspace(-1e5, 1e5, 400001)]
    inside = [c for c in chord if float(hexagon_projection(c)) <= r_in]
    assert inside
    best = min(abs(P0[1] + A[1] @ c) for c in inside)
    assert abs(P0[1] + A[1] @ v) <= best + 1e-6 * (1 + best)


def test_torque_first_beyond_reach_takes_the_vertex_with_the_most_torque():
    r_in = 300.0
    w = 2.0 * r_in / np.sqrt(3.0)
    A, P0 = np.array([[-0.02, -0.15], [0.01, -0.003]]), np.array([80.0, 2.0])  # e_T = 80 Nm: out of reach
    v, reached = _torque_first(A, P0, r_in, w)
    assert not reached
    vertices = [w * np.array([np.cos(k * np.pi / 3), np.sin(k * np.pi / 3)]) for k in range(6)]
    gains = [A[0] @ x for x in vertices]  # e_T moves by A[0] v: the most negative is best for e_T > 0
    assert np.allclose(v, vertices[int(np.argmin(gains))], atol=1e-9)


#: Drive 24 of `benchmarks/bench_drives.py` (seed 0): L_d/L_q = 4.7, so MTPA needs i_d > 0 and
#: following it slews the torque at 0.45 of eq. (7)'s rate.
SLOW_SLEW = dict(p=1, r_s=3.5550150017025075, psi_m=0.18911972843166847, L_d=0.020035869389521455,
                 L_q=0.004286845691430353, J_m=0.0063538624564179365, J_l=0.026995230227368765,
                 c=7836.422640007509, h=5.7228672473983184e-05, v_dc=699.5981898580574, I_max=70.46699729894894)


def test_the_torque_first_ptc_settles_a_drive_that_mtpa_slows():
    """Drive 24's 30 % step (no current noise): with the PTC that follows MTPA in every period it
    took 8.5x its settle optimum (on eq. (7)'s plan: rule 7 keeps it here, as its slower plan's LQR
    region would refuse the drive); torque-first, on the same plan, at most 1.5x (measured 1.39x),
    within the current limit."""
    import dataclasses

    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.ptc import torque_first_on
    from tscontrol.control.tuning import torque_mode_config
    from tscontrol.optimal.stpm import AbstractSTPM
    from tscontrol.params import DrivePars, mtpa_slew_factor
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    pars = DrivePars(**SLOW_SLEW)
    assert mtpa_slew_factor(pars) < 0.5 and torque_first_on(pars, PTCConfig())
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    T_opt = AbstractSTPM(pars).solve(np.zeros(4), ref, 0.0, target="settle").T
    mtpa = torque_mode_config(pars, base=ControllerConfig(ptc=PTCConfig(torque_first=False)))
    tf = torque_mode_config(pars)
    assert mtpa.planning_modulation_margin is None and tf.planning_modulation_margin is None
    runs = {k: run_drive_step(pars, ref, duration=0.03, noise_std=0.0, controller_config=c)
            for k, c in (("mtpa", mtpa), ("torque_first", tf))}
    t = {k: r.metrics()["time_to_band"] / T_opt for k, r in runs.items()}
    assert t["torque_first"] < 1.5 and t["mtpa"] > 4.0
    assert runs["torque_first"].i_s.max() <= 1.02 * pars.I_max


def test_table_1s_ray_always_finds_a_sector_so_it_is_built_without_the_no_sector_voltage(pars, ptc):
    """Table 1's vertex of eq. (48) lies far beyond what one period's voltage reaches
    (`ray_can_miss` false): on 20,000 random inputs over its range the ray always finds its sector,
    and its PTC is built without the no-sector voltage and without torque-first (the paper's)."""
    from tscontrol.control.ptc import ray_can_miss, torque_first_on
    from tscontrol.params import DrivePars

    assert not ray_can_miss(pars, PTCConfig()) and not torque_first_on(pars, PTCConfig())
    assert ray_can_miss(DrivePars(**FOLDED), PTCConfig())
    rng = np.random.default_rng(0)
    n = 20000
    i_dq = rng.uniform(-1.1, 1.1, (2, n)) * pars.I_max
    omega = rng.uniform(-2000.0, 2000.0, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    duty = rng.uniform(0.0, 1.0, (3, n))
    T_ref = rng.uniform(-1.2, 1.2, n) * pars.abstract.x0_hat
    out = ptc.map(n)(i_dq, omega, theta, duty, T_ref, np.full(n, pars.v_dc))
    assert np.all(np.asarray(out[ptc.name_out().index("sector")]).ravel() >= 1)


def test_the_torque_first_ptcs_generated_c_equals_python(tmp_path):
    """Drive 24's controller (torque-first PTC, the no-sector voltage) as double C: on every period
    of its 30 % step, torque-first periods among them, the compiled step equals the Python one."""
    import casadi as ca

    from tscontrol import codegen
    from tscontrol.codegen.controller import generate_controller
    from tscontrol.control import controller as ctl
    from tscontrol.control.ptc import ray_can_miss, torque_first_on
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.params import DrivePars
    from tscontrol.sim.drive_loop import replay
    from tscontrol.sim.scenarios import deployed_reachable_range, run_drive_step

    if codegen.compiler() is None:
        pytest.skip("no C compiler (apt-get install gcc)")
    pars = DrivePars(**SLOW_SLEW)
    cc = default_controller_config(pars)
    assert torque_first_on(pars, cc.ptc) and ray_can_miss(pars, cc.ptc)
    so = codegen.compile_shared(generate_controller(pars, tmp_path, controller_config=cc))
    f = ctl.controller_step_function(pars, cc)
    ref = -round(0.3 * deployed_reachable_range(pars)[1], 4)
    run = run_drive_step(pars, ref, duration=0.006, controller_config=cc)
    assert np.any(run["lambda"][2:] < 1.0)  # periods where the ray falls short: torque-first's
    inputs = replay(pars, f, run.X0, run.U)["inputs"]
    n = len(inputs)
    X = [np.column_stack([np.asarray(row[j], float).ravel() for row in inputs]) for j in range(8)]
    want = f.map(n)(*X)
    got = ca.external("controller_step", str(so)).map(n)(*X)
    worst = max(float(codegen.relative_difference(np.array(g), np.array(w)).max()) for g, w in zip(got, want))
    assert worst <= 1e-12, worst


def test_torque_first_keeps_the_current_in_its_disc_or_says_it_cannot():
    """With the current disc: where the least-|e_d| point of the line e_T = 0 would take the current
    out of the disc, the voltage is the nearest point of the line whose current stays in it; where
    no point of the line does (the torque is beyond the current limit), ``ok`` is false."""
    r_in = 300.0
    w = 2.0 * r_in / np.sqrt(3.0)
    A, P0 = np.array([[-0.02, -0.15], [0.01, -0.003]]), np.array([0.8, 2.0])
    M = np.array([[0.01, 0.0], [0.0, 0.004]])
    v_free, _ = _torque_first(A, P0, r_in, w)
    i0 = np.array([0.0, 9.0])
    I_free = np.linalg.norm(i0 + M @ v_free)
    I_lim = 0.5 * (I_free + np.linalg.norm(i0 + M @ (-P0[0] * A[0] / (A[0] @ A[0]))))
    v, ok = _torque_first(A, P0, r_in, w, disc=(i0, M, I_lim))
    assert ok and I_lim < I_free
    assert abs(P0[0] + A[0] @ v) < 1e-9  # still on the line
    assert np.linalg.norm(i0 + M @ v) <= I_lim * (1 + 1e-9)  # in the disc, at its edge
    assert np.linalg.norm(i0 + M @ v) >= I_lim * (1 - 1e-9)
    _, ok = _torque_first(A, P0, r_in, w, disc=(i0, M, 0.5 * np.linalg.norm(i0)))
    assert not ok


def test_torque_first_does_not_slow_speed_mode_at_the_current_limit():
    """Fig. 5's speed run on Table 1 with ``L_d = 0.045 H`` (torque-first): start-up and reversal
    spend long arcs at the torque limit, where the torque is the MTPA torque at ``I_lim``.
    Torque-first without the current disc parked the current off MTPA on the circle (start-up 0.170
    s, reversal 0.237 s against the MTPA PTC's 0.151 s and 0.198 s); with it (where the line
    e_T = 0 leaves the disc, the current sent along the torque's gradient to the circle) the
    settling times are within 5 % of the MTPA PTC's."""
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.params import DrivePars
    from tscontrol.sim.scenarios import run_speed_scenario

    pars = DrivePars(L_d=0.045)
    t = {}
    for tf in (None, False):
        cc = default_controller_config(pars, base=ControllerConfig(ptc=PTCConfig(torque_first=tf)))
        m = run_speed_scenario(pars, duration=1.0, controller_config=cc).metrics()
        t[tf] = (m["startup_settling_time"], m["reversal_settling_time"], m["load_settling_time"])
    assert all(a <= 1.05 * b for a, b in zip(t[None], t[False])), t
