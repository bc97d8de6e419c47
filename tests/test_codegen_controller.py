"""The controller's generated C: (a) the SQTOC + LQR decision, (b) the whole controller step.

Strict compilation (double and float), no heap/stdio/file symbols, work sizes, equivalence
with the CasADi functions over >= 10,000 random inputs reaching every SQTOC mode, the
hand-written ``tsc_controller`` layer against the Python ``Controller``, the example and
Makefile, the CLI, and the closed loop of the Fig. 4 step with the compiled controller.
"""

import ctypes
import dataclasses
import json
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from tscontrol import DrivePars, codegen
from tscontrol.codegen.controller import _upper_ident
from tscontrol.sim.drive_loop import replay
from sqtoc_inputs import sqtoc_samples
from tscontrol.cli import main as cli_main
from tscontrol.control import controller as ctl
from tscontrol.control import sqtoc
from tscontrol.control.safety import FAULT_BITS

pytestmark = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler (apt install gcc)")

N_RANDOM = 10_000
#: the modes of the default (settle-aware) SQTOC: every mode, the capture included
DEFAULT_MODES = set(sqtoc.MODES.values())


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float"])
def built(request, table1_c, tmp_path_factory):
    float_type = request.param
    out = tmp_path_factory.mktemp("ctl_float" if float_type else "ctl_double")
    gen = table1_c(out, float_type=float_type)
    objs = codegen.compile_objects(gen)
    so = codegen.compile_shared(gen)
    return gen, objs, so


@pytest.fixture(scope="module")
def fig4(pars):
    """The Fig. 4 step (``run_drive_step(pars, -7.3)``: 0 -> -7.3 Nm from rest, average-inverter
    drive, measurement noise) re-run period by period with the Python controller."""
    from tscontrol.sim.scenarios import run_drive_step

    run = run_drive_step(pars, -7.3)
    X0 = run.X0
    py = replay(pars, ctl.controller_step_function(pars), X0, run.U)
    # the period-by-period loop is the scenario's compiled loop
    np.testing.assert_allclose(py["x"][:-1], run.Y[:, :6], rtol=1e-9, atol=1e-9)
    return X0, run.U, py


def controller_inputs(pars, fig4, n, rng):
    """Controller-step inputs: the recorded closed loop, perturbed, plus wide random ones."""
    _, _, py = fig4
    rec = py["inputs"]
    a = pars.abstract
    cols = [np.zeros((3, n)), np.zeros((1, n)), np.zeros((1, n)), np.zeros((1, n)), np.zeros((1, n)),
            np.zeros((ctl.N_MEM, n)), np.zeros((1, n)), np.zeros((1, n))]
    for k in range(n):
        i_abc, theta, v_dc, ref, mode, mem, tick, seq = rec[k % len(rec)]
        mem = mem.copy()
        if k % 2:  # random prior of the mechanics: reaches every SQTOC mode
            omega_m = rng.uniform(-300, 300)
            theta_m = rng.uniform(-np.pi, np.pi)
            T_s = rng.uniform(-1.5, 1.5) * a.x0_hat / a.sigma
            ctl.MEM_LAYOUT.set(mem, "x_prior", [omega_m, theta_m, T_s, omega_m + rng.normal() * 20, rng.uniform(-3, 3)])
            mem[ctl.MEM_LABELS.index("pi_integrator")] = rng.uniform(-5, 5)
            mem[ctl.MEM_LABELS.index("lqr_prev")] = float(rng.uniform() < 0.5)
            i_abc = rng.uniform(-20, 20, 3)
            i_abc[2] = -i_abc[0] - i_abc[1] + rng.normal() * 0.1  # a star point: no zero sequence
            theta = rng.uniform(0, 2 * np.pi)
            v_dc = rng.uniform(450, 650)
            ref = rng.uniform(-1.2, 1.2) * a.x0_hat / a.sigma
            mode = float(rng.uniform() < 0.2)
            if mode:
                ref = rng.uniform(-300, 300)
        for c, v in zip(cols, (i_abc, theta, v_dc, ref, mode, mem, tick, seq)):
            c[:, k] = np.asarray(v, float).ravel()
    return cols


def as_list(r):
    return [np.array(x) for x in (r if isinstance(r, (list, tuple)) else [r])]


# ------------------------------------------------------------------ clean C, sizes
def test_the_shared_generation_is_a_fresh_one(built, pars, tmp_path):
    """The tests share one generation per real type (``conftest.table1_c``, copied into each
    test's folder): it is what a fresh ``generate_controller`` writes, byte for byte."""
    gen, _, _ = built
    fresh = codegen.generate_controller(pars, tmp_path, float_type=gen.float_type)
    names = sorted(p.name for p in fresh.out_dir.iterdir())
    assert names == sorted(p.name for p in (fresh.source, fresh.header, fresh.wrapper_source, fresh.wrapper_header,
                                            fresh.main, fresh.makefile, fresh.params_file, fresh.manifest))
    for name in names:
        assert (gen.out_dir / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert dataclasses.replace(fresh, out_dir=gen.out_dir, **{
        f: gen.out_dir / getattr(fresh, f).name for f in ("source", "header", "wrapper_source", "wrapper_header",
                                                          "main", "makefile", "params_file", "manifest")}) == gen


def test_generates_both_functions_with_banners(built, pars):
    gen, _, _ = built
    assert list(gen.functions) == ["sqtoc", "controller_step"]
    for p in (gen.source, gen.header, gen.wrapper_source, gen.wrapper_header, gen.main):
        head = p.read_text()[:800]
        assert gen.params_hash in head and "CasADi " + ca.__version__ in head
    h = gen.wrapper_header.read_text()
    for name, code in sqtoc.MODES.items():
        assert f"#define TSC_SQTOC_MODE_{_upper_ident(name)} {code}" in h
    assert f"#define TSC_N_MEM {ctl.N_MEM}" in h
    assert "int tsc_controller_isr(" in h and "int tsc_sqtoc(" in h
    assert json.loads(gen.manifest.read_text())["params_sha256"] == gen.params_hash


def test_no_heap_stdio_or_file_symbols(built):
    gen, objs, _ = built
    for o in objs:
        if o.stem == "main":
            continue
        assert not codegen.undefined_symbols(o) & codegen.FORBIDDEN_SYMBOLS


def test_work_sizes(built, pars):
    gen, _, so = built
    fa = codegen.sqtoc_decision_function(pars)
    fb = ctl.controller_step_function(pars)
    declared = codegen.header_sizes(gen.wrapper_header)
    for f in (fa, fb):
        want = (f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w())
        assert declared["TSC_" + f.name().upper()] == want
    lib = ctypes.CDLL(str(so))
    assert lib.tsc_init() == 0 and lib.tsc_check_work_sizes() == 0


# ------------------------------------------------------------------ equivalence
def test_sqtoc_equivalence_over_every_mode(built, pars):
    gen, _, so = built
    f = sqtoc.sqtoc_function(pars)
    X = sqtoc_samples(pars, N_RANDOM, np.random.default_rng(11))
    # the Python SQTOC itself (all outputs); the C has its first three, T_e_ref, mode, lqr_active
    want = as_list(f.map(N_RANDOM)(*X))[:3]
    modes = set(np.round(want[f.index_out("mode")].ravel()).astype(int))
    assert modes == DEFAULT_MODES, modes
    if not gen.float_type:
        got = as_list(ca.external("sqtoc", str(so)).map(N_RANDOM)(*X))
        assert len(got) == 3
        worst = max(float(codegen.relative_difference(g, w).max()) for g, w in zip(got, want))
        assert worst <= 1e-12, worst
    else:
        cf = codegen.CFunction(so, gen.functions["sqtoc"], float_type=True)
        outs = [cf(*[x[:, k] for x in X]) for k in range(N_RANDOM)]
        T = np.array([o[0][0] for o in outs])
        T_py = want[0].ravel()
        m = np.array([o[f.index_out("mode")][0] for o in outs])
        agree = np.mean(m == want[f.index_out("mode")].ravel())
        err = np.abs(T - T_py)
        print(f"float sqtoc: mode agrees on {100 * agree:.2f} % of {N_RANDOM}; |T_e_ref error| "
              f"median {np.median(err):.3g}, p99 {np.quantile(err, 0.99):.3g}, max {err.max():.3g} Nm")
        # near a switching surface one float rounding may flip the bang-bang decision
        assert agree >= 0.99
        # float rounding only (measured: p99 1.2e-6 Nm); 3-4 significant digits in the literals
        # are far beyond either bound.  Outside the blended mode max 9.3e-6 Nm.  The blended
        # mode divides by the difference of two plans' misses of the settle Gamma, which in
        # float keeps 4-5 digits on states far from the reference (|x2| of 80-430 rad/s): max
        # 0.0162 Nm, 0.11 % of x0_hat, on 85 blended inputs (the paper's Gamma: max 3.9e-4 Nm)
        blended = want[f.index_out("mode")].ravel() == sqtoc.MODES["blended"]
        assert np.quantile(err, 0.99) < 1e-5
        assert err[~blended].max() < 2e-3
        assert err[blended].max() < 0.02


def test_controller_step_equivalence(built, pars, fig4):
    gen, _, so = built
    f = ctl.controller_step_function(pars)
    X = controller_inputs(pars, fig4, N_RANDOM, np.random.default_rng(12))
    want = as_list(f.map(N_RANDOM)(*X))
    i_mode = ctl.DIAG_LABELS.index("sqtoc_mode")
    mode = np.round(want[2][i_mode]).astype(int)
    # every SQTOC mode, the safe state (no law) and both ways to the LQR: held from the last
    # period (the step's short cut, the SQTOC not evaluated) and entered through the SQTOC
    assert set(mode) == DEFAULT_MODES | {ctl.MODE_NONE}, set(mode)
    lqr_prev = X[5][ctl.MEM_LABELS.index("lqr_prev")] > 0.5
    lqr = mode == sqtoc.MODES["lqr"]
    assert np.any(lqr & lqr_prev) and np.any(lqr & ~lqr_prev)
    if not gen.float_type:
        got = as_list(ca.external("controller_step", str(so)).map(N_RANDOM)(*X))
        worst = max(float(codegen.relative_difference(g, w).max()) for g, w in zip(got, want))
        assert worst <= 1e-12, worst
    else:
        cf = codegen.CFunction(so, gen.functions["controller_step"], float_type=True)
        duty = np.array([cf(*[x[:, k] for x in X])[0] for k in range(N_RANDOM)]).T
        err = np.abs(duty - want[0])
        print(f"float controller_step: |duty error| median {np.median(err):.3g}, "
              f"p99 {np.quantile(err, 0.99):.3g}, max {err.max():.3g}")
        assert np.all((duty >= 0) & (duty <= 1))
        # float rounding only (measured: p99 1.2e-6); the blended SQTOC decisions carry their
        # float error of test_sqtoc_equivalence_over_every_mode into the duty (max 3.8e-4)
        blended = mode == sqtoc.MODES["blended"]
        assert np.quantile(err, 0.99) < 1e-5
        assert err[:, ~blended].max() < 1e-4
        assert err[:, blended].max() < 1e-3


def test_tsc_controller_layer_matches_python_controller(built, pars, fig4):
    """tsc_controller_init + tsc_controller_isr (the hand-written layer) against the Python
    Controller (double) or the raw CasADi entry point chained by hand (float)."""
    gen, _, so = built
    lib = ctypes.CDLL(str(so))
    real = ctypes.c_float if gen.float_type else ctypes.c_double
    n_mem, n_diag = ctl.N_MEM, len(ctl.DIAG_LABELS)

    class TscController(ctypes.Structure):
        _fields_ = [("mem", real * n_mem), ("diag", real * n_diag)]

    c = TscController()
    lib.tsc_controller_init(ctypes.byref(c))
    mem0 = ctl.initial_memory(pars)
    np.testing.assert_array_equal(np.array(c.mem), mem0.astype(np.float32) if gen.float_type else mem0)
    lib.tsc_controller_isr.argtypes = [
        ctypes.POINTER(TscController), ctypes.POINTER(real), real, real, real, ctypes.c_int, ctypes.POINTER(real),
    ]
    if gen.float_type:
        raw = codegen.CFunction(so, gen.functions["controller_step"], float_type=True)
        mem = np.array(c.mem, float)

        def reference(i_abc, theta, v_dc, ref):
            nonlocal mem
            ticks = [ctl.next_counter(mem[ctl.MEM_LABELS.index(n)]) for n in ("last_tick", "last_seq")]
            duty, mem, diag = raw(i_abc, theta, v_dc, ref, ctl.MODE_TORQUE, mem, *ticks)
            return duty, mem, diag
    else:
        py = ctl.Controller(pars)

        def reference(i_abc, theta, v_dc, ref):
            duty = py.step(i_abc, theta, v_dc, ref)
            return duty, py.mem, np.array([py.diag[k] for k in ctl.DIAG_LABELS])

    _, _, rec = fig4
    duty = (real * 3)()
    for i_abc, theta, v_dc, ref, *_ in rec["inputs"][:200]:
        i = (real * 3)(*i_abc)
        assert lib.tsc_controller_isr(ctypes.byref(c), i, theta, v_dc, ref, ctl.MODE_TORQUE, duty) == 0
        d_ref, m_ref, g_ref = reference(i_abc, theta, v_dc, ref)
        np.testing.assert_array_equal(np.array(duty, float), d_ref)
    np.testing.assert_array_equal(np.array(c.mem, float), m_ref)
    np.testing.assert_array_equal(np.array(c.diag, float), g_ref)


# ------------------------------------------------------------------ closed loop
def test_fig4_closed_loop_with_compiled_controller(built, pars, fig4):
    gen, _, so = built
    X0, U, py = fig4
    if not gen.float_type:
        ext = ca.external("controller_step", str(so))
        c = replay(pars, ext, X0, U)
        np.testing.assert_array_equal(c["x"], py["x"])
        np.testing.assert_array_equal(c["duty"], py["duty"])
    else:
        cf = codegen.CFunction(so, gen.functions["controller_step"], float_type=True)
        c = replay(pars, cf, X0, U)
        from tscontrol.targets import band_halfwidth

        x3_ref = U[-1, 5]
        settled = slice(len(U) * 2 // 3, None)  # the last third (t > 20 ms): in the LQR's hands
        dev_f = np.abs(c["x"][settled, 4] - x3_ref).max()
        dev_d = np.abs(py["x"][settled, 4] - x3_ref).max()
        dT_s = np.abs(c["x"][:, 4] - py["x"][:, 4]).max()
        i_T = ctl.DIAG_LABELS.index("T_e_ref")
        dT_e = np.abs(c["diag"][:, i_T] - py["diag"][:, i_T])
        print(f"float closed loop (Fig. 4, {len(U)} periods): max |T_s - T_s(double)| = {dT_s:.3g} Nm, "
              f"max |T_e_ref - T_e_ref(double)| = {dT_e.max():.3g} Nm, p99 {np.quantile(dT_e, 0.99):.3g} Nm, "
              f"T_e_ref differs by > 0.1 Nm in {int(np.sum(dT_e > 0.1))} periods; max |T_s - x3_ref| "
              f"over the last third: float {dev_f:.3g} Nm, double {dev_d:.3g} Nm")
        # the trajectories part where a discrete decision (LQR exit, bang-bang sign) flips on
        # a rounding; the float controller still holds T_s in the target band
        assert dev_f <= band_halfwidth(pars)[3]
        # and it follows the double loop up to float rounding (measured: max |dT_s| 6.0e-4 Nm,
        # max |dT_e_ref| 3.4e-3 Nm; literals rounded to 4 digits give 0.22 Nm and 5.1 Nm)
        assert dT_s < 1e-3
        assert dT_e.max() < 1e-2


# ------------------------------------------------------------------ example, Makefile, CLI
@pytest.mark.skipif(shutil.which("make") is None, reason="no make (apt install make)")
def test_example_runs(built):
    gen, _, _ = built
    subprocess.run(["make", "-s", "clean"], cwd=gen.out_dir, check=True, capture_output=True)
    proc = subprocess.run(["make", "-s", "CC=" + codegen.compiler()], cwd=gen.out_dir, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run(["./example"], cwd=gen.out_dir, capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.startswith("duty = "), run.stdout + run.stderr
    duty = [float(v.strip(",")) for v in run.stdout.split()[2:5]]
    assert all(0.0 <= d <= 1.0 for d in duty)


def test_cli(tmp_path, capsys, pars):
    toml = tmp_path / "drive.toml"
    pars.scaled(J_l=1.1).to_toml(toml)
    out = tmp_path / "c"
    assert cli_main(["codegen", "--out", str(out), "--params", str(toml), "--float", "--check"]) == 0
    text = capsys.readouterr().out
    assert "check: compiled warning-free" in text and "tsc_controller_step" in text
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["real"] == "float"
    assert manifest["params_sha256"] != codegen.params_hash(pars)
    assert DrivePars.from_toml(out / "params.toml") == pars.scaled(J_l=1.1)
    assert cli_main(["codegen", "--out", str(tmp_path / "x"), "--params", str(tmp_path / "missing.toml")]) == 2


def test_mx_step_equals_the_flat_sx_reference_bit_for_bit(pars, fig4):
    """The step evaluates only the branches that apply (MX conditionals); the flat SX form
    evaluates all of them and selects: the same values, on inputs that take every branch
    (every SQTOC mode, the LQR held and entered, the safe state, invalid samples, missed
    periods)."""
    n = 3000
    X = controller_inputs(pars, fig4, n, np.random.default_rng(21))
    # missed periods (the catch-up branch) in a fifth of the inputs
    X[6][0, ::5] = (X[5][ctl.MEM_LABELS.index("last_tick"), ::5] + 1 + np.arange(0, n, 5) % 4) % 65536
    f = ctl.controller_step_function(pars)
    assert f.is_a("MXFunction")
    g = ctl.controller_reference_function(pars)
    assert g.is_a("SXFunction")
    got = as_list(f.map(n)(*X))
    want = as_list(g.map(n)(*X))
    for a, b in zip(got, want):
        assert np.array_equal(a, b)
    diag = got[2]
    mode = np.round(diag[ctl.DIAG_LABELS.index("sqtoc_mode")]).astype(int)
    assert ctl.MODE_NONE in mode and sqtoc.MODES["lqr"] in mode
    flags = np.round(diag[ctl.DIAG_LABELS.index("fault_flags")]).astype(int)
    assert np.mean(flags & FAULT_BITS["missed_period"] > 0) > 0.1  # the catch-up branch


def test_lqr_hold_is_the_sqtocs_lqr_branch(pars):
    """The step decides the LQR hold before (and instead of) the SQTOC: where
    ``lqr_hold`` holds, the SQTOC's output is its torque bit for bit and says LQR; where the
    latch is set and it does not hold, the SQTOC hands back (fails if the SQTOC's LQR part
    changes without ``lqr_hold``)."""
    cfg = ctl.ControllerConfig()
    S = sqtoc_samples(pars, 20000, np.random.default_rng(5))
    S[3][:] = 1.0  # the latch set: the hold case
    x, d, r, lp = (ca.SX.sym(n, k) for n, k in (("x", 4), ("d", 1), ("r", 1), ("lp", 1)))
    hold_f = ca.Function("hold", [x, d, r, lp], list(ctl.lqr_hold(pars, cfg, x, d, r, lp)))
    hold, T = (np.asarray(v).ravel() for v in hold_f.map(S[0].shape[1])(*S[:4]))
    out = ctl.outer_function(pars, cfg).map(S[0].shape[1])(*S)
    T_sq, mode_sq, act_sq = (np.asarray(v).ravel() for v in out[:3])
    held = hold > 0.5
    assert held.sum() > 500 and (~held).sum() > 500
    assert np.array_equal(T[held], T_sq[held])
    assert np.all(mode_sq[held] == sqtoc.MODES["lqr"]) and np.all(act_sq[held] == 1.0)
    assert np.all(act_sq[~held] == 0.0)
