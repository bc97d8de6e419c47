"""The controller's generated C on other compilers: clang (both real types, the strict flags
of the Makefile, and the warning classes of ``-Weverything`` that the post-processing
removes) and the bare-metal ``make arm`` target (Cortex-M4F, float).

Each compiler is optional: a missing one skips its tests with the package to install.
"""

import shutil
import subprocess

import pytest

from tscontrol import codegen

CLANG = shutil.which("clang")
ARM_CC = shutil.which("arm-none-eabi-gcc")
MAKE = shutil.which("make")
needs_make = pytest.mark.skipif(MAKE is None, reason="no make (apt-get install make)")
needs_clang = pytest.mark.skipif(CLANG is None, reason="no clang (apt-get install clang)")
needs_arm = pytest.mark.skipif(ARM_CC is None, reason="no arm-none-eabi-gcc (apt-get install gcc-arm-none-eabi)")

#: -Weverything classes that the generator's output must not trigger (they were CasADi's
#: real-to-_Bool truth tests, helpers and exports without prototypes, and the (void) marks
#: before declarations).  -Wfloat-equal stays: the controller compares integer-valued
#: counters exactly on purpose (tscontrol.control.safety).
FIXED_CLASSES = ("-Wfloat-conversion", "-Wmissing-prototypes", "-Wdeclaration-after-statement")


@pytest.fixture(scope="module")
def variants(tmp_path_factory, table1_c):
    """``variants(float_type)``: the controller's C, one folder per real type."""
    cache = {}

    def get(float_type):
        if float_type not in cache:
            out = tmp_path_factory.mktemp("float" if float_type else "double")
            cache[float_type] = table1_c(out, float_type=float_type)
        return cache[float_type]

    return get


@pytest.fixture(params=[False, True], ids=["double", "float"])
def generated(request, variants):
    return variants(request.param)


def _make(gen, *args):
    subprocess.run([MAKE, "-s", "clean"], cwd=gen.out_dir, check=True, capture_output=True)
    return subprocess.run([MAKE, "-s", *args], cwd=gen.out_dir, capture_output=True, text=True)


@needs_make
@needs_clang
def test_clang_builds_both_variants_with_the_strict_flags(generated):
    proc = _make(generated, "CC=" + CLANG)
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr, proc.stderr
    run = subprocess.run(["./example"], cwd=generated.out_dir, capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.startswith("duty = "), run.stdout + run.stderr


@needs_clang
def test_clang_weverything_has_none_of_the_generators_warnings(generated):
    warnings = []
    for src in (*generated.library_sources, generated.main):
        proc = subprocess.run(
            [CLANG, "-std=c99", "-O2", "-Weverything", "-ferror-limit=0", "-I", str(generated.out_dir), "-c",
             str(src), "-o", "/dev/null"],
            capture_output=True, text=True,
        )
        assert proc.returncode == 0, proc.stderr
        warnings += [line for line in proc.stderr.splitlines() if "warning:" in line]
    fixed = [w for w in warnings if any(f"[{c}" in w or f",{c}" in w for c in FIXED_CLASSES)]
    assert not fixed, fixed[:5]


@needs_make
@needs_arm
def test_make_arm_cross_compiles_without_heap_stdio_or_files(variants):
    generated = variants(True)  # make arm is meant for the float variant (single-precision FPU)
    proc = _make(generated, "arm")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stderr, proc.stderr
    assert "no heap, stdio or file symbols" in proc.stdout
    undefined = set((generated.out_dir / "arm-undefined.txt").read_text().split())
    assert "sinf" in undefined and not undefined & codegen.FORBIDDEN_SYMBOLS, undefined
    assert not any(s in undefined for s in ("sin", "cos", "sqrt")), undefined  # no double libm on the M4F


@needs_make
@needs_arm
def test_make_arm_refuses_a_heap_call(variants, tmp_path):
    generated = variants(True)
    work = tmp_path / "leak"
    shutil.copytree(generated.out_dir, work)
    wrapper = work / f"{codegen.WRAPPER_NAME}.c"
    wrapper.write_text(wrapper.read_text() + "\n#include <stdlib.h>\nvoid *tsc_leak(void);\n"
                       "void *tsc_leak(void) { return malloc(4); }\n")
    proc = subprocess.run([MAKE, "-s", "arm"], cwd=work, capture_output=True, text=True)
    assert proc.returncode != 0 and "forbidden symbols referenced: malloc" in proc.stdout, proc.stdout + proc.stderr
