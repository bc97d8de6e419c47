"""The C post-processing of CasADi's output (``tscontrol.codegen.postprocess``) and the
template substitution, on small C strings; the rewritten truth tests also compiled and
run against the original expressions on special values (NaN, signed zeros, infinities)."""

import subprocess

import pytest

from tscontrol.codegen import _templates, postprocess
from tscontrol.codegen.build import compiler
from tscontrol.errors import TscontrolError


def test_float_postprocess_leaves_comments_and_names_alone():
    src = "/* 0.5 sin(x) */ a=0.5; b=1e-3; c=2.E+1; d=sin(a)+casadi_fmax(a,b)+fabs (b); e=x12; s=\"1.5\";"
    out = postprocess.float_code(src)
    assert out.startswith("/* 0.5 sin(x) */")
    assert "a=0.5f;" in out and "b=1e-3f;" in out and "c=2.E+1f;" in out
    assert "sinf(a)" in out and "casadi_fmax(a,b)" in out and "fabsf (b)" in out
    assert "e=x12;" in out and 's="1.5";' in out


def test_float_postprocess_keeps_tiny_guards_nonzero():
    notes = []
    out = postprocess.float_code("a=1.0000000000000000e-300; b=1e+300; c=1e-30;", notes)
    assert "a=1.17549435e-38f;" in out and "b=3.40282347e+38f;" in out and "c=1e-30f;" in out
    assert len(notes) == 2 and all(n.startswith("float:") for n in notes)


def test_unused_parameters_are_marked():
    src = "static int f(const double** arg, double* w, int mem) {\n  return arg[0][0] > 0;\n}\nvoid g(int mem) {\n}\n"
    out = postprocess.mark_unused_parameters(src)
    assert "(void)w;" in out and "(void)mem;" in out and "(void)arg;" not in out
    assert out.count("(void)mem;") == 2


def test_unused_parameter_marks_follow_the_declarations():
    src = ("static int f(const casadi_real** arg, casadi_real* w, int mem) {\n"
           "  casadi_real a0, a1;\n  casadi_int i;\n  a0=arg[0][0];\n  return 0;\n}\n")
    out = postprocess.mark_unused_parameters(src)
    assert "  casadi_int i;\n  (void)w;\n  (void)mem;\n  a0=arg[0][0];" in out
    # a declaration with an initialiser is a statement boundary the marks do not cross
    src2 = "int g(int a, int b) {\n  int c = a;\n  return c;\n}\n"
    assert "int g(int a, int b) {\n  (void)b;\n  int c = a;" in postprocess.mark_unused_parameters(src2)
    # CasADi's MX code declares its work pointers at offsets (``*w0=w+73``): still declarations
    src3 = ("static int h(const casadi_real** arg, casadi_real** res, casadi_real* w, int mem) {\n"
            "  casadi_real **res1=res+3, *rr, *w00=w+73, w01;\n  const casadi_real **arg1=arg+8, *cs;\n"
            "  w01=arg[0][0];\n  rr=w00; cs=arg1[0]; res1[0]=rr; *rr=*cs+w01;\n  return 0;\n}\n")
    assert "const casadi_real **arg1=arg+8, *cs;\n  (void)mem;\n  w01=arg[0][0];" in \
        postprocess.mark_unused_parameters(src3)


def test_truth_values_become_comparisons():
    src = ("  a01=(a01?a02:0);\n  a04=(!a04);\n  a05=(a05&&a06);\n  a07=(a07||a08);\n"
           "  a0=arg[0]? arg[0][0] : 0;\n  if (res[0]!=0) res[0][0]=a1;\n  /* (a01?a02:0) (!a04) */\n")
    out = postprocess.explicit_truth_values(src)
    assert "a01=(a01!=0.?a02:0);" in out
    assert "a04=(a04==0.);" in out
    assert "a05=(a05!=0.&&a06!=0.);" in out
    assert "a07=(a07!=0.||a08!=0.);" in out
    # pointer tests, other code and comments are left alone
    assert "a0=arg[0]? arg[0][0] : 0;" in out and "if (res[0]!=0) res[0][0]=a1;" in out
    assert "/* (a01?a02:0) (!a04) */" in out
    # in float, the literal gets its suffix like every other
    assert "(a01!=0.f?a02:0)" in postprocess.float_code(out)


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("real", ["double", "float"])
def test_truth_value_rewrite_keeps_every_value(tmp_path, real):
    """Compiled and run: the rewritten expressions equal the original ones on special values."""
    exprs = ["(a1?a2:0)", "(!a1)", "(a1&&a2)", "(a1||a2)"]
    rewritten = [postprocess.explicit_truth_values(e) for e in exprs]
    assert all(r != e for r, e in zip(rewritten, exprs))
    if real == "float":
        rewritten = [postprocess.float_code(r) for r in rewritten]
    checks = "\n".join(
        f"      r = {e}; s = {r}; if (!(r == s || (r != r && s != s))) bad++;" for e, r in zip(exprs, rewritten)
    )
    src = f"""#include <math.h>
#include <stdio.h>
typedef {real} casadi_real;
int main(void) {{
  casadi_real v[9];
  int i, j, bad = 0;
  v[0] = 0; v[1] = (casadi_real)(-0.0); v[2] = 1; v[3] = (casadi_real)(-2.5); v[4] = (casadi_real)NAN;
  v[5] = (casadi_real)INFINITY; v[6] = -v[5]; v[7] = (casadi_real)1e-30; v[8] = 3;
  for (i = 0; i < 9; ++i)
    for (j = 0; j < 9; ++j) {{
      casadi_real a1 = v[i], a2 = v[j], r, s;
{checks}
    }}
  printf("%d\\n", bad);
  return bad != 0;
}}
"""
    c = tmp_path / "t.c"
    c.write_text(src)
    exe = tmp_path / "t"
    subprocess.run([compiler(), "-std=c99", "-O2", "-o", str(exe), str(c), "-lm"], check=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "0", proc.stdout


_CASADI_MINMAX = """static casadi_real casadi_fmax(casadi_real x, casadi_real y) {
/* Pre-c99 compatibility */
#if __STDC_VERSION__ < 199901L
  return x>y ? x : y;
#else
  return fmax(x, y);
#endif
}

static casadi_real casadi_fmin(casadi_real x, casadi_real y) {
/* Pre-c99 compatibility */
#if __STDC_VERSION__ < 199901L
  return x<y ? x : y;
#else
  return fmin(x, y);
#endif
}
"""


def test_fmin_fmax_helpers_compare_instead_of_calling_libm():
    out = postprocess.inline_fmin_fmax(_CASADI_MINMAX + "r = casadi_fmin(a, casadi_fmax(b, c));\n")
    assert "fmin(x, y)" not in out and "fmax(x, y)" not in out
    assert "return (x < y || isnan(y)) ? x : y;" in out and "return (x > y || isnan(y)) ? x : y;" in out
    assert out.endswith("r = casadi_fmin(a, casadi_fmax(b, c));\n")
    with pytest.raises(TscontrolError, match="casadi_fmin"):
        postprocess.inline_fmin_fmax("casadi_real casadi_fmin(casadi_real a, casadi_real b) { return a; }\n"
                                     "r = casadi_fmin(a, b);\n")


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("real", ["double", "float"])
def test_inlined_fmin_fmax_equal_libm_on_special_values(tmp_path, real):
    """Compiled and run: the helpers give libm's fmin/fmax on NaN, infinities and signed zeros
    (bitwise on x86-64 glibc, whose minsd/maxsd return the second operand on ties)."""
    import platform

    helpers = postprocess.inline_fmin_fmax(_CASADI_MINMAX)
    lib_min, lib_max = ("fminf", "fmaxf") if real == "float" else ("fmin", "fmax")
    bitwise = int(platform.machine() in ("x86_64", "AMD64"))
    src = f"""#include <math.h>
#include <stdio.h>
#include <string.h>
typedef {real} casadi_real;
{helpers}
static int same(casadi_real r, casadi_real s, int bitwise) {{
  if (r != r) return s != s;
  return bitwise ? !memcmp(&r, &s, sizeof r) : r == s;
}}
int main(void) {{
  casadi_real v[9];
  int i, j, bad = 0;
  v[0] = 0; v[1] = (casadi_real)(-0.0); v[2] = 1; v[3] = (casadi_real)(-2.5); v[4] = (casadi_real)NAN;
  v[5] = (casadi_real)INFINITY; v[6] = -v[5]; v[7] = (casadi_real)1e-30; v[8] = 3;
  for (i = 0; i < 9; ++i)
    for (j = 0; j < 9; ++j) {{
      bad += !same(casadi_fmin(v[i], v[j]), {lib_min}(v[i], v[j]), {bitwise});
      bad += !same(casadi_fmax(v[i], v[j]), {lib_max}(v[i], v[j]), {bitwise});
    }}
  printf("%d\\n", bad);
  return bad != 0;
}}
"""
    c = tmp_path / "t.c"
    c.write_text(src)
    exe = tmp_path / "t"
    subprocess.run([compiler(), "-std=c99", "-O2", "-o", str(exe), str(c), "-lm"], check=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "0", proc.stdout


def test_helpers_become_static_when_used():
    src = ("casadi_real casadi_fmin(casadi_real x, casadi_real y) {\n  return x<y ? x : y;\n}\n"
           "casadi_real casadi_sq(casadi_real x) { return x*x;}\n"
           "static void casadi_f0(casadi_real* r) { r[0] = casadi_fmin(r[1], r[2]); }\n")
    out = postprocess.static_helpers(src)
    assert out.startswith("static casadi_real casadi_fmin(")
    assert "\ncasadi_real casadi_sq(" in out  # unused: static would be -Wunused-function


_MX_TAIL = """static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                     int mem) {
  casadi_real **res1=res+3, *w08=w+84, w09, *w15=w+283, *w16=w+286, *w17=w+357;
  const casadi_real **arg1=arg+8;
  (void)mem;
  arg1[0]=arg[0];
  res1[0]=w08;
  if (casadi_f2(arg1, res1, iw, w, 0)) return 1;
  arg1[0]=w08;
  res1[0]=w15;
  res1[1]=w16;
  res1[2]=w17;
  if (casadi_f18(arg1, res1, iw, w, 0)) return 1;
  casadi_copy(w15, 3, res[0]);
  casadi_copy(w16, 71, res[1]);
  casadi_copy(w17, 34, res[2]);
  return 0;
}
"""


def test_last_call_writes_the_outputs_in_place():
    out = postprocess.direct_outputs(_MX_TAIL)
    assert "casadi_copy" not in out
    assert "  res1[0]=res[0];\n  res1[1]=res[1];\n  res1[2]=res[2];\n  if (casadi_f18(" in out
    # the work pointers no longer used lose their declarations; the others stay
    assert "casadi_real **res1=res+3, *w08=w+84, w09;\n" in out
    assert "  res1[0]=w08;\n  if (casadi_f2(" in out
    # a copy of a part, or of a vector copied twice, is left alone
    twice = _MX_TAIL.replace("casadi_copy(w16, 71, res[1]);", "casadi_copy(w15, 3, res[1]);")
    out2 = postprocess.direct_outputs(twice)
    assert "casadi_copy(w15, 3, res[0]);" in out2 and "casadi_copy(w15, 3, res[1]);" in out2
    assert "res1[0]=w15;" in out2 and "res1[1]=w16;" in out2 and "*w15=w+283" in out2
    assert "res1[2]=res[2];" in out2 and "*w17" not in out2
    # not the function's last statements: unchanged
    later = _MX_TAIL.replace("  return 0;\n}", "  w09=1.;\n  return 0;\n}")
    assert postprocess.direct_outputs(later) == later


def test_own_header_is_included_after_math_h():
    src = "/* x */\n#include <math.h>\n\nint f(void) { return 0; }\n"
    out = postprocess.include_own_header(src, "gen.h")
    assert out == '/* x */\n#include <math.h>\n#include "gen.h"\n\nint f(void) { return 0; }\n'
    with pytest.raises(TscontrolError):
        postprocess.include_own_header("int f(void);\n", "gen.h")


def test_template_render_blocks_and_inline_markers(monkeypatch):
    monkeypatch.setattr(_templates, "load", lambda name: "a @X@ b\n@BLOCK@\nend @X@\n")
    assert _templates.render("t", X="1", BLOCK="") == "a 1 b\nend 1\n"
    assert _templates.render("t", X="1", BLOCK="l1\nl2\n") == "a 1 b\nl1\nl2\nend 1\n"
    # a value is never scanned for markers
    assert _templates.render("t", X="@BLOCK@", BLOCK="") == "a @BLOCK@ b\nend @BLOCK@\n"
    with pytest.raises(TscontrolError, match="missing"):
        _templates.render("t", X="1")
    with pytest.raises(TscontrolError, match="unused"):
        _templates.render("t", X="1", BLOCK="", Y="2")
    with pytest.raises(TscontrolError, match="newline"):
        _templates.render("t", X="1", BLOCK="no newline")



def test_codegen_and_the_build_module_import_no_simulator():
    """Layer direction: the generator and the shared compiler check import nothing from
    ``tscontrol.sim``, ``compare`` or ``cli`` (checked in a fresh interpreter)."""
    import sys

    code = (
        "import sys, tscontrol; a = set(sys.modules); import tscontrol._build; "
        "print(sorted(m for m in set(sys.modules) - a if m.startswith('tscontrol')));"
        "import tscontrol.codegen; "
        "print(sorted(m for m in sys.modules if m.split('.')[:2] in (['tscontrol', 'sim'], ['tscontrol', 'compare'],"
        " ['tscontrol', 'cli'])))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    build_imports, upward = proc.stdout.splitlines()
    assert build_imports == "['tscontrol._build']", build_imports
    assert upward == "[]", upward


def test_no_upward_import_anywhere_in_codegen_sources():
    """Also imports inside functions: none of ``tscontrol.codegen`` or ``tscontrol._build``
    names ``tscontrol.sim``, ``compare`` or ``cli`` (the drive replay lives in sim)."""
    import ast
    from pathlib import Path

    import tscontrol

    root = Path(tscontrol.__file__).parent
    bad = []
    for path in [root / "_build.py", *sorted((root / "codegen").glob("*.py"))]:
        for node in ast.walk(ast.parse(path.read_text())):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            bad += [(path.name, m) for m in mods
                    if m.split(".")[:2] in (["tscontrol", "sim"], ["tscontrol", "compare"], ["tscontrol", "cli"])]
    assert not bad, bad


def test_switch_indices_need_no_64_bit_cast():
    """A two-case switch tests |index| >= 1, a multi-case one casts to int; the switches of the
    generated controller are all rewritten."""
    two = ("static int casadi_f3(const casadi_real** arg) {\n  if (arg[0] ? casadi_to_int(*arg[0]) : 0) {\n"
           "    return 1;\n  }\n  return 0;\n}\n")
    many = "  switch (arg[0] ? casadi_to_int(*arg[0]) : 0) {\n    case 0:\n"
    assert "(*arg[0] >= 1. || *arg[0] <= -1.)" in postprocess.int_free_switches(two)
    assert "casadi_to_int" not in postprocess.int_free_switches(two)
    assert postprocess.int_free_switches(many) == "  switch (arg[0] ? (int) *arg[0] : 0) {\n    case 0:\n"


@pytest.mark.parametrize("real", ["double", "float"])
def test_switch_index_test_equals_the_cast(tmp_path, real):
    """Compiled and run: ``|x| >= 1`` is nonzero exactly when the 64-bit cast is, on indices
    around every integer in [-3, 3] and large ones."""
    src = f"""#include <stdio.h>
typedef {real} casadi_real;
typedef long long casadi_int;
#define casadi_to_int(x) ((casadi_int) x)
int main(void) {{
  casadi_real v[] = {{0, (casadi_real)(-0.0), (casadi_real)0.5, (casadi_real)-0.5, (casadi_real)0.99999994,
                     (casadi_real)-0.99999994, 1, -1, (casadi_real)1.5, 2, -2, 3, (casadi_real)-2.5, (casadi_real)1e9,
                     (casadi_real)-1e9, (casadi_real)1e-30}};
  int i, bad = 0;
  for (i = 0; i < (int)(sizeof v / sizeof v[0]); ++i) {{
    const casadi_real *p = &v[i];
    const casadi_real **arg = &p;
    bad += (arg[0] ? casadi_to_int(*arg[0]) : 0) != 0 ? !(arg[0] ? (*arg[0] >= 1. || *arg[0] <= -1.) : 0)
                                                    : (arg[0] ? (*arg[0] >= 1. || *arg[0] <= -1.) : 0);
  }}
  printf("%d\\n", bad);
  return bad != 0;
}}
"""
    c = tmp_path / "t.c"
    c.write_text(src)
    exe = tmp_path / "t"
    subprocess.run([compiler(), "-std=c99", "-O2", "-o", str(exe), str(c)], check=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "0", proc.stdout


def test_null_tests_go_only_where_every_call_passes_a_work_pointer():
    """A part called with work-vector pointers loses its null tests; an exported function, an
    output handed through (res1[1]=res[0]) and a part called with a caller's pointer keep them."""
    src = """/* part:(i0[2],i1)->(o0[2],o1) */
static int casadi_f2(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  a0=arg[0]? arg[0][1] : 0;
  a1=arg[1]? arg[1][0] : 0;
  if (res[0]!=0) res[0][0]=a0;
  if (res[1]!=0) res[1][0]=a1;
  return 0;
}

/* other:(i0)->(o0) */
static int casadi_f3(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  a0=arg[0]? arg[0][0] : 0;
  if (res[0]!=0) res[0][0]=a0;
  return 0;
}

/* main:(x[2],y)->(r[2],s) */
static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real **res1=res+2, *w00=w+4, w01;
  const casadi_real **arg1=arg+2, *wr02;
  wr02 = arg[1] ? arg[1] : casadi_zeros;
  arg1[0]=w00;
  arg1[1]=wr02;
  res1[0]=w00;
  res1[1]=res[1];
  if (casadi_f2(arg1, res1, iw, w, 0)) return 1;
  arg1[0]=arg[0];
  res1[0]=(&w01);
  if (casadi_f3(arg1, res1, iw, w, 0)) return 1;
  return 0;
}

/* main:(x[2],y)->(r[2],s) */
CASADI_SYMBOL_EXPORT int main_f(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f1(arg, res, iw, w, mem);
}
"""
    out = postprocess.nonnull_internal_pointers(src)
    part = out[out.index("casadi_f2("):out.index("/* other")]
    assert "a0=arg[0][1];" in part and "a1=arg[1][0];" in part and "  res[0][0]=a0;" in part
    assert "if (res[1]!=0) res[1][0]=a1;" in part  # handed the caller's output
    other = out[out.index("casadi_f3("):out.index("/* main")]
    assert "a0=arg[0]? arg[0][0] : 0;" in other and "  res[0][0]=a0;" in other  # the caller's input
    assert out[out.index("/* main"):] == src[src.index("/* main"):]  # the MX body and the export as they were


_SCRATCH_SRC = """/* part:(i0[2],i1)->(o0[3],o1) */
static int casadi_f2(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real a0, a1;
  a0=arg[0]? arg[0][1] : 0;
  a1=arg[1]? arg[1][0] : 0;
  if (res[0]!=0) res[0][0]=a0;
  if (res[0]!=0) res[0][2]=a1;
  if (res[1]!=0) res[1][0]=a1;
  return 0;
}

/* main:(x[2],y)->(r[3],s) */
static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real **res1=res+2, *w00=w+4, w01;
  const casadi_real **arg1=arg+2;
  casadi_copy(arg[0], 2, w00);
  w01 = arg[1] ? arg[1][0] : 0;
  arg1[0]=w00;
  arg1[1]=(&w01);
  res1[0]=res[0];
  res1[1]=res[1];
  if (casadi_f2(arg1, res1, iw, w, 0)) return 1;
  return 0;
}
"""


def test_null_outputs_of_the_last_call_get_a_scratch_and_lose_their_tests():
    """The last call's outputs handed through from the caller point at w[0..4) when null (no input
    lies there, the SX callee uses no work vector); the callee then stores without tests."""
    out = postprocess.scratch_null_outputs(_SCRATCH_SRC)
    assert "  res1[0]=res[0] ? res[0] : w;\n  res1[1]=res[1] ? res[1] : w;\n" in out
    out = postprocess.nonnull_internal_pointers(out)
    part = out[:out.index("/* main")]
    assert "  res[0][0]=a0;" in part and "  res[0][2]=a1;" in part and "  res[1][0]=a1;" in part
    assert "if (res[" not in part
    # a callee that uses the work vector, or an output larger than the free part: unchanged
    uses_w = _SCRATCH_SRC.replace("  a0=arg[0]? arg[0][1] : 0;", "  a0=w[0];")
    assert postprocess.scratch_null_outputs(uses_w) == uses_w
    small = _SCRATCH_SRC.replace("*w00=w+4", "*w00=w+2")
    assert postprocess.scratch_null_outputs(small) == small


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
def test_controller_step_with_null_outputs_writes_the_others_unchanged(tmp_path, table1_c):
    """The generated step called with each output pointer null in turn (CasADi's convention allows
    it) writes the other outputs exactly as with all three, and writes nothing through a null one."""
    from tscontrol import DrivePars
    from tscontrol.codegen import generate_controller

    gen = table1_c(tmp_path / "gen")
    c = tmp_path / "nullout.c"
    c.write_text("""#include <stdio.h>
#include <string.h>
#include "tscontrol_controller.h"
#include "tscontrol_casadi.h"
static const casadi_real *arg[TSC_CONTROLLER_STEP_SZ_ARG];
static casadi_real *res[TSC_CONTROLLER_STEP_SZ_RES];
static casadi_real w[TSC_CONTROLLER_STEP_SZ_W];
int main(void) {
  casadi_real i_abc[3] = {1.5, -0.5, -1.0}, th = 0.3, vdc = 560., ref = -2., mode = 0., tick = 0., seq = 0.;
  casadi_real mem[TSC_N_MEM], out[3][TSC_N_MEM + 3], ref_out[3][TSC_N_MEM + 3];
  int n[3] = {3, TSC_N_MEM, TSC_N_DIAG}, j, k;
  memcpy(mem, tsc_controller_mem_init, sizeof mem);
  arg[0] = i_abc; arg[1] = &th; arg[2] = &vdc; arg[3] = &ref; arg[4] = &mode; arg[5] = mem;
  arg[6] = &tick; arg[7] = &seq;
  for (k = 0; k < 3; ++k) res[k] = ref_out[k];
  if (controller_step(arg, res, 0, w, 0)) return 1;
  for (j = 0; j < 3; ++j) {
    for (k = 0; k < 3; ++k) { memset(out[k], 0x7f, sizeof out[k]); res[k] = k == j ? 0 : out[k]; }
    if (controller_step(arg, res, 0, w, 0)) return 1;
    for (k = 0; k < 3; ++k)
      if (k != j && memcmp(out[k], ref_out[k], n[k] * sizeof(casadi_real))) { printf("differs %d %d\\n", j, k); return 2; }
  }
  printf("ok\\n");
  return 0;
}
""")
    exe = tmp_path / "nullout"
    subprocess.run([compiler(), "-std=c99", "-O2", "-I", str(gen.out_dir), "-o", str(exe), str(c),
                    *map(str, gen.library_sources), "-lm"], check=True)
    r = subprocess.run([str(exe)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout


def test_truth_values_become_int_variables():
    src = """static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  casadi_real a0, a1, a2;
  a0=arg[0]? arg[0][0] : 0;
  a1=arg[1]? arg[1][0] : 0;
  a2=(a0<a1);
  a1=(a2?a0:0);
  a2=(!a2);
  a0=(a2&&a0);
  a1=(a1+a0);
  if (res[0]!=0) res[0][0]=a1;
  return 0;
}
"""
    out = postprocess.int_truth_values(src)
    body = out[out.index("{"):]
    assert "  casadi_real a0, a1, a2, a3;\n  int b0, b1, b2;\n" in body
    assert "b0=(a0<a1);" in body and "a2=(b0?a0:0);" in body and "b1=(!b0);" in body
    assert "b2=(b1&&a0!=0.);" in body and "a3=(a2+(casadi_real)b2);" in body and "res[0][0]=a3;" in body
    # CasADi's if_else(c, x, y): one selection, +0. as the sum added it
    pair = src.replace("  a2=(!a2);\n  a0=(a2&&a0);\n  a1=(a1+a0);",
                       "  a2=(!a2);\n  a0=(a2?a0:0);\n  a1=(a1+a0);")
    fused = postprocess.int_truth_values(pair)
    assert "  a4=((b0?a0:a0)+0.);\n  if (res[0]!=0) res[0][0]=a4;" in fused and "b1=" not in fused
    assert "  casadi_real a0, a1, a4;\n  int b0;\n" in fused  # the variables that are still assigned
    # not a straight-line SX body: unchanged
    loop = src.replace("  return 0;", "  for (;;) {}\n  return 0;")
    assert postprocess.int_truth_values(loop) == loop


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("real", ["double", "float"])
def test_int_truth_values_keep_every_value(tmp_path, real):
    """A CasADi SX function full of tests, compiled with and without the int truth values: the
    same bits of every output on special values (NaN, +-0, +-inf), signed zeros included (a NaN
    is compared as NaN: gcc does not keep the sign of a NaN through a negation or a selection)."""
    import casadi as ca

    x, y, z = (ca.SX.sym(n) for n in "xyz")
    c = ca.logic_or(x < y, ca.logic_and(y <= z, ca.logic_not(x == z)))
    outs = [ca.if_else(c, x * y, z - x), c + x, ca.if_else(ca.logic_not(x != y), -0.0 * z, y) + (z > 0),
            ca.fmax(ca.if_else(c, x, 0.0), z) * c, ca.logic_and(x, y) - ca.logic_or(z, x),
            ca.if_else(x < y, z, -z), ca.if_else(y >= z, ca.fmax(x, 0.0), ca.sin(z)) * 2.0,
            ca.fmin(ca.fmax(x, -2.5), 2.5), ca.fmin(ca.fmax(y * z, -1.0), 1.0) + ca.fmin(ca.fmax(z, 0.0), 1.0),
            x / ca.copysign(ca.fmax(ca.fabs(y), 1.0), y),
            ca.if_else(ca.fabs(z) <= 2.5, z, 0.0) + ca.if_else(z > 2.5, 2.5, 0.0) - ca.if_else(z < -2.5, 2.5, 0.0)]
    f = ca.Function("f", [x, y, z], [ca.vertcat(*outs)])
    cg = ca.CodeGenerator("t_raw", {"with_header": False, "casadi_real": real})
    cg.add(f)
    # fmin/fmax as the pipeline writes them (libm's may return either zero of fmax(+0, -0))
    raw = postprocess.inline_fmin_fmax(postprocess.static_helpers(cg.dump()))
    variants = {"plain": raw, "int": postprocess.int_truth_values(raw)}
    assert variants["int"] != raw and "int b0" in variants["int"]
    assert variants["int"].count("+0.);") >= 3  # the if_else pairs fused
    assert variants["int"].count("=(fabs(a") == 4  # two symmetric boxes (not [0, 1]), the divisor, the saturation
    assert "?a" in variants["int"] and ":copysign(" in variants["int"]
    assert "+0.:(a" in variants["int"]  # the saturation that maps NaN to 0, one chain of tests
    vals = "0., -0., 1., -2.5, NAN, INFINITY, -INFINITY, 3., 2.5, -1."  # the boxes' ends too
    results = {}
    for name, text in variants.items():
        text = postprocess.mark_unused_parameters(postprocess.explicit_truth_values(text))
        if real == "float":
            text = postprocess.float_code(text)
        (tmp_path / f"{name}.c").write_text(text + f"""
#include <stdio.h>
#include <string.h>
int main(void) {{
  const {real} v[] = {{{vals}}};
  {real} a[3], r[11];
  const {real} *arg[3] = {{a, a + 1, a + 2}};
  {real} *res[1] = {{r}};
  unsigned char b[sizeof r[0]];
  int i, j, k, m;
  for (i = 0; i < 10; ++i) for (j = 0; j < 10; ++j) for (k = 0; k < 10; ++k) {{
    a[0] = v[i]; a[1] = v[j]; a[2] = v[k];
    f(arg, res, 0, 0, 0);
    for (m = 0; m < 11; ++m) {{
      unsigned int q;
      if (r[m] != r[m]) {{ printf(" nan"); continue; }}  /* any NaN (gcc keeps no NaN sign) */
      memcpy(b, &r[m], sizeof r[m]);
      printf(" ");
      for (q = 0; q < sizeof r[m]; ++q) printf("%02x", b[q]);
    }}
    printf("\\n");
  }}
  return 0;
}}
""")
        exe = tmp_path / name
        subprocess.run([compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                        "-Wno-unused-function", "-o", str(exe), str(tmp_path / f"{name}.c"), "-lm"], check=True)
        results[name] = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    assert results["int"] == results["plain"] and len(results["int"].splitlines()) == 1000
