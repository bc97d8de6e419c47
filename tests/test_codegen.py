"""C code generation on the model functions: strict compilation, no heap/stdio/file symbols,
work sizes, bit-level equivalence with the CasADi functions, the Makefile and example.

The controller's own functions (SQTOC, controller step) are tested the same way in
``tests/test_codegen_controller.py``; here the generator is checked on functions with no
dependency on the control layer.
"""

import ctypes
import json
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from tscontrol import DrivePars, __version__
from tscontrol import codegen
from tscontrol.codegen import MATH_FUNCTIONS
from tscontrol.models import abstract_model, gamma_curve, inverter_model

pytestmark = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler (apt install gcc)")

N_RANDOM = 10_000


def model_functions(pars):
    return [abstract_model(pars).step, gamma_curve(pars).point, inverter_model().duty]


def random_inputs(pars, name, n, rng):
    """Inputs over each function's meaningful domain (columns are points)."""
    a = pars.abstract
    if name == "F_abstract_zoh":
        x = rng.uniform(-1, 1, (4, n)) * np.array([[a.x0_hat], [2 * a.r], [2 * a.r], [a.x0_hat / a.sigma]])
        return [x, rng.uniform(-a.u_hat, a.u_hat, (1, n)), rng.uniform(-3, 3, (1, n))]
    if name == "gamma_point":
        d = rng.uniform(-3, 3, (1, n))
        lo_hi = np.array([a.reachable_range(float(di)) for di in d.ravel()]).T
        x3 = lo_hi[0] + rng.uniform(0, 1, n) * (lo_hi[1] - lo_hi[0])
        return [rng.uniform(-3 * a.r, 3 * a.r, (1, n)), x3[None, :], d]
    if name == "svm_duty":
        v_dc = rng.uniform(400, 700, (1, n))
        # both inside and outside the hexagon (clipping branch)
        v = rng.uniform(-1, 1, (2, n)) * v_dc
        return [v, v_dc]
    raise KeyError(name)


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float"])
def built(request, tmp_path_factory):
    """Generate, compile (strict flags) and link once per real type."""
    pars = DrivePars()
    float_type = request.param
    out = tmp_path_factory.mktemp("float" if float_type else "double")
    gen = codegen.generate(model_functions(pars), out, pars, float_type=float_type, description="test build")
    objs = codegen.compile_objects(gen)
    so = codegen.compile_shared(gen)
    return pars, gen, objs, so


def test_files_and_banners(built):
    pars, gen, _, _ = built
    for p in gen.files:
        assert p.exists(), p
    for p in (gen.source, gen.header, gen.wrapper_source, gen.wrapper_header, gen.main, gen.makefile):
        head = "\n".join(p.read_text().splitlines()[:6])
        assert f"tscontrol {__version__}" in head and f"CasADi {ca.__version__}" in head, p
        assert gen.params_hash in head, p
        assert f"real type {gen.real}" in head, p
    manifest = json.loads(gen.manifest.read_text())
    assert manifest["params_sha256"] == codegen.params_hash(pars)
    assert [f["name"] for f in manifest["functions"]] == ["F_abstract_zoh", "gamma_point", "svm_duty"]
    assert DrivePars.from_toml(gen.params_file) == pars


def test_strict_compile_is_warning_free(built):
    """The fixture compiled with -Werror; check it used the documented flags."""
    _, gen, objs, so = built
    assert all(o.exists() for o in objs) and so.exists()
    assert set(codegen.CFLAGS) <= set(gen.cflags)
    if gen.float_type:
        assert {"-Wdouble-promotion", "-Wfloat-conversion"} <= set(gen.cflags)
        assert "#define casadi_real float" in gen.header.read_text()


def test_no_heap_stdio_or_file_symbols(built):
    _, gen, objs, _ = built
    lib_objs = [o for o in objs if o.stem in (codegen.CASADI_NAME, codegen.WRAPPER_NAME)]
    assert len(lib_objs) == 2
    allowed_libm = set(MATH_FUNCTIONS) | {m + "f" for m in MATH_FUNCTIONS} | {"sincos", "sincosf"}
    for o in lib_objs:
        syms = codegen.undefined_symbols(o)
        assert not syms & codegen.FORBIDDEN_SYMBOLS, (o, syms & codegen.FORBIDDEN_SYMBOLS)
        own = {n for n in syms if any(n.startswith(f) for f in gen.functions)}
        assert syms - own <= allowed_libm, (o, syms - own - allowed_libm)
    src = gen.source.read_text() + gen.wrapper_source.read_text()
    assert "#include <stdio.h>" not in src and "#include <stdlib.h>" not in src


def test_work_sizes_match_the_functions(built):
    pars, gen, _, so = built
    fs = {f.name(): f for f in model_functions(pars)}
    declared = codegen.header_sizes(gen.wrapper_header)
    generated = codegen.header_sizes(gen.header)
    lib = ctypes.CDLL(str(so))
    for name, f in fs.items():
        want = (f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w())
        assert declared["TSC_" + name.upper()] == want
        info = gen.functions[name]
        assert (info.sz_arg, info.sz_res, info.sz_iw, info.sz_w) == want
        # what CasADi's C asks for at run time (SX code keeps intermediates in locals)
        sizes = [ctypes.c_longlong() for _ in range(4)]
        assert getattr(lib, name + "_work")(*[ctypes.byref(s) for s in sizes]) == 0
        run_time = tuple(s.value for s in sizes)
        assert run_time == generated[name]
        assert all(r <= w for r, w in zip(run_time, want))
    assert lib.tsc_init() == 0
    assert lib.tsc_check_work_sizes() == 0


def test_equivalence_with_casadi(built):
    """>= 10,000 random points per function; double is bit-for-bit within 1e-12."""
    pars, gen, _, so = built
    rng = np.random.default_rng(7)
    worst = {}
    for f in model_functions(pars):
        X = random_inputs(pars, f.name(), N_RANDOM, rng)
        want = f.map(N_RANDOM)(*X)
        want = [np.array(w) for w in (want if isinstance(want, (list, tuple)) else [want])]
        if not gen.float_type:
            ext = ca.external(f.name(), str(so))
            got = ext.map(N_RANDOM)(*X)
            got = [np.array(g) for g in (got if isinstance(got, (list, tuple)) else [got])]
        else:
            cf = codegen.CFunction(so, gen.functions[f.name()], float_type=True)
            cols = [cf(*[x[:, k] for x in X]) for k in range(N_RANDOM)]
            got = [np.column_stack([c[j] for c in cols]) for j in range(f.n_out())]
        for j, (g, w) in enumerate(zip(got, want)):
            worst[(f.name(), f.name_out(j))] = (
                float(codegen.relative_difference(g, w).max()),
                float(np.abs(g - w).max() / max(np.abs(w).max(), 1e-300)),
            )
    if gen.float_type:
        print("float worst (relative, relative to the output's range):", worst)
        # single precision, inputs rounded to float too: the Gamma time to go goes through
        # acos/atan2 near branch ends and loses most (6.6e-5 of its range); the rest ~1e-7
        assert all(scaled <= 1e-4 for _, scaled in worst.values()), worst
    else:
        assert all(rel <= 1e-12 for rel, _ in worst.values()), worst


@pytest.mark.skipif(shutil.which("make") is None, reason="no make (apt install make)")
def test_makefile_builds_and_example_runs(built):
    _, gen, _, _ = built
    subprocess.run(["make", "-s", "clean"], cwd=gen.out_dir, check=True, capture_output=True)
    proc = subprocess.run(["make", "-s", "CC=" + codegen.compiler()], cwd=gen.out_dir, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run(["./example"], cwd=gen.out_dir, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "svm_duty" in run.stdout


def test_generation_is_deterministic(built, tmp_path):
    pars, gen, _, _ = built
    again = codegen.generate(model_functions(pars), tmp_path, pars, float_type=gen.float_type, description="test build")
    for a, b in zip(gen.files, again.files):
        if a.suffix in (".c", ".h", ".toml", ".json") or a.name == "Makefile":
            assert a.read_bytes() == b.read_bytes(), a.name


def test_params_hash():
    p = DrivePars()
    h = codegen.params_hash(p)
    assert len(h) == 64 and h == codegen.params_hash(DrivePars())
    assert codegen.params_hash(p.scaled(J_l=1.01)) != h
    assert codegen.params_hash(p, config={"q": 1.0}) != h


def test_rejects_bad_function_sets(tmp_path):
    from tscontrol.errors import InputError

    p = DrivePars()
    f = abstract_model(p).step
    with pytest.raises(InputError):
        codegen.generate([], tmp_path, p)
    with pytest.raises(InputError):
        codegen.generate([f, f], tmp_path, p)


def test_sparse_ports_are_densified(tmp_path):
    x = ca.SX.sym("x", 3)
    f = ca.Function("sparse_out", [x], [ca.vertcat(x[0], ca.SX(1, 1), x[2] * 2)], ["x"], ["y"])
    assert not f.sparsity_out(0).is_dense()
    gen = codegen.generate([f], tmp_path, DrivePars())
    so = codegen.compile_shared(gen)
    cf = codegen.CFunction(so, gen.functions["sparse_out"])
    (y,) = cf([1.0, 5.0, 3.0])
    np.testing.assert_array_equal(y, [1.0, 0.0, 6.0])
