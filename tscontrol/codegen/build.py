"""Building generated C: the strict compile, ``nm -u``, a ctypes caller, the C bench harness.

The compiler is the one of :func:`tscontrol._build.compiler` (``$CC``, else ``gcc``, else
``cc``), the same the simulators' JIT uses.

* :func:`compile_objects`, :func:`compile_shared`: the library (and the example) with the
  strict flags of :attr:`GeneratedCode.cflags <tscontrol.codegen.generate.GeneratedCode.cflags>`;
* :func:`undefined_symbols` (``nm -u``) against :data:`FORBIDDEN_SYMBOLS`;
* :func:`header_sizes`: the ``*_SZ_*`` work sizes declared in a header;
* :class:`CFunction`: one generated function of a shared library called through ctypes
  (both real types; ``casadi.external`` loads only ``double``);
* :func:`bench_harness_source`, :func:`build_bench`, :func:`run_bench`: a C timing harness.

This module imports nothing from ``tscontrol.sim``, ``compare`` or ``cli``.
"""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from tscontrol._build import compiler, run as _run
from tscontrol.codegen._templates import render
from tscontrol.codegen.generate import FORBIDDEN_SYMBOLS, WRAPPER_NAME, FunctionInfo, GeneratedCode, c_real_literal
from tscontrol.errors import InputError, TscontrolError

def _compiler() -> str:
    cc = compiler()
    if cc is None:
        raise TscontrolError("no C compiler ($CC, gcc or cc) on PATH")
    return cc


__all__ = [
    "FORBIDDEN_SYMBOLS", "CFunction", "bench_harness_source", "build_bench", "compile_objects", "compile_shared",
    "compiler", "input_tables", "relative_difference", "run_bench", "undefined_symbols",
]


def compile_objects(gen: GeneratedCode, build_dir=None, extra_flags=()) -> list[Path]:
    """Compile the library sources to object files with the strict flags; returns their paths.

    Raises :class:`~tscontrol.errors.TscontrolError` with the compiler's messages on any
    warning (``-Werror``) or error.
    """
    cc = _compiler()
    build_dir = Path(build_dir or gen.out_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in gen.library_sources + ((gen.main,) if gen.main else ()):
        obj = build_dir / (src.stem + ".o")
        _run([cc, *gen.cflags, *extra_flags, "-I", str(gen.out_dir), "-c", str(src), "-o", str(obj)])
        objs.append(obj)
    return objs


def compile_shared(gen: GeneratedCode, path=None, extra_flags=()) -> Path:
    """Build the library (generated functions + wrapper) as a shared object, strict flags."""
    cc = _compiler()
    path = Path(path or gen.out_dir / "libtscontrol.so")
    _run([cc, *gen.cflags, *extra_flags, "-fPIC", "-shared", "-o", str(path), *map(str, gen.library_sources), "-lm"])
    return path


def undefined_symbols(obj) -> set[str]:
    """External symbols an object file references (``nm -u``), without leading underscores."""
    nm = shutil.which("nm")
    if nm is None:
        raise TscontrolError("nm not on PATH")
    out = _run([nm, "-u", str(obj)]).stdout
    syms = set()
    for line in out.splitlines():
        parts = line.split()
        if parts:
            syms.add(parts[-1].split("@")[0].lstrip("_"))
    return syms


class CFunction:
    """Call one generated function of a shared library through ctypes.

    Works for both real types (``casadi.external`` only loads ``double``).  Inputs are
    array-likes of the ports' sizes; returns a tuple of numpy arrays (shape (nnz,)), in
    the library's precision converted to float64.

    One call costs a few microseconds of ctypes overhead; for many points on a
    ``double`` library, ``casadi.external(name, lib).map(N)`` is faster.
    """

    def __init__(self, lib_path, info: FunctionInfo, float_type: bool = False):
        self.info = info
        self.lib = ctypes.CDLL(str(lib_path))
        self.real = ctypes.c_float if float_type else ctypes.c_double
        self.np_real = np.float32 if float_type else np.float64
        self._f = getattr(self.lib, info.name)
        P = ctypes.POINTER(self.real)
        self._f.argtypes = [
            ctypes.POINTER(P),
            ctypes.POINTER(P),
            ctypes.POINTER(ctypes.c_longlong),
            P,
            ctypes.c_int,
        ]
        self._f.restype = ctypes.c_int
        self._in = [np.zeros(p.nnz, self.np_real) for p in info.inputs]
        self._out = [np.zeros(p.nnz, self.np_real) for p in info.outputs]
        self._arg = (P * max(info.sz_arg, 1))(*[a.ctypes.data_as(P) for a in self._in])
        self._res = (P * max(info.sz_res, 1))(*[a.ctypes.data_as(P) for a in self._out])
        self._iw = (ctypes.c_longlong * max(info.sz_iw, 1))()
        self._w = (self.real * max(info.sz_w, 1))()

    def __call__(self, *inputs):
        if len(inputs) != len(self._in):
            raise InputError(f"{self.info.name}: expected {len(self._in)} inputs, got {len(inputs)}")
        for buf, x in zip(self._in, inputs):
            buf[:] = np.asarray(x, float).ravel(order="F")
        flag = self._f(self._arg, self._res, self._iw, self._w, 0)
        if flag:
            raise TscontrolError(f"{self.info.name} returned {flag}")
        return tuple(o.astype(float) for o in self._out)


def relative_difference(a, b) -> np.ndarray:
    """Elementwise ``|a - b| / max(|a|, |b|)`` (0 where both are equal, including both 0)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    num = np.abs(a - b)
    den = np.maximum(np.abs(a), np.abs(b))
    out = np.zeros(np.broadcast(a, b).shape)
    nz = num > 0
    out[nz] = num[nz] / den[nz]
    return out


# ------------------------------------------------------------------------ C benchmark
def bench_harness_source(gen: GeneratedCode, samples: Mapping[str, Sequence[Sequence]]) -> str:
    """C source of a timing harness for the wrapper functions of ``gen``.

    ``samples[name]`` is a list of input tuples (one array-like per port); the harness
    cycles through them.  ``./bench CALLS BATCH`` times ``CALLS`` calls of each function
    in batches of ``BATCH`` with ``clock_gettime(CLOCK_MONOTONIC)`` and prints one line
    per function: ``name median_ns min_ns max_ns calls`` (ns per call over the batches).
    The fixed text is ``templates/bench.c``.
    """
    body = []
    for name, pts in samples.items():
        info = gen.functions[name]
        first = info.outputs[0]
        ref = f"out_{name}.{first.field}" + ("" if first.nnz == 1 else "[0]")
        body.append(render("bench_loop.c", W=info.wrapper, NAME=name, K=len(pts), REF=ref))
    inputs = input_tables(gen, samples)
    return render("bench.c", WRAPPER_NAME=WRAPPER_NAME, INPUTS="".join(inputs), BODY="".join(body))


def input_tables(gen: GeneratedCode, samples: Mapping[str, Sequence[Sequence]]) -> list[str]:
    """C text of one ``static const tsc_<name>_in in_<name>[K]`` table (and an output struct
    ``out_<name>``) per function of ``samples`` (``templates/bench_inputs.c``)."""
    fl = gen.float_type
    inputs = []
    for name, pts in samples.items():
        info = gen.functions[name]
        w = info.wrapper
        k = len(pts)
        inits = []
        for pt in pts:
            fields = []
            for port, val in zip(info.inputs, pt):
                v = np.asarray(val, float).ravel(order="F")
                if v.size != port.nnz:
                    raise InputError(f"bench: {name}.{port.name} needs {port.nnz} values, got {v.size}")
                lits = [_sample_literal(x, fl) for x in v]
                fields.append(lits[0] if port.nnz == 1 else "{" + ", ".join(lits) + "}")
            inits.append("  {" + ", ".join(fields) + "}")
        inputs.append(render("bench_inputs.c", W=w, NAME=name, K=k, ROWS=",\n".join(inits) + "\n"))
    return inputs


def _sample_literal(x, float_type) -> str:
    """A C literal of one recorded input; NaN and infinities (fault inputs) via ``<math.h>``."""
    if np.isfinite(x):
        return c_real_literal(x, float_type)
    cast = "(float)" if float_type else "(double)"
    return f"{cast}NAN" if np.isnan(x) else f"{'-' if x < 0 else ''}{cast}INFINITY"


def build_bench(gen: GeneratedCode, samples, build_dir=None, opt="-O2") -> Path:
    """Write and compile the harness of :func:`bench_harness_source`; returns the executable."""
    cc = _compiler()
    build_dir = Path(build_dir or gen.out_dir)
    src = build_dir / "bench.c"
    src.write_text(bench_harness_source(gen, samples))
    exe = build_dir / "bench"
    flags = [f for f in gen.cflags if f != "-O2"] + opt.split()
    _run([cc, *flags, "-I", str(gen.out_dir), "-o", str(exe), str(src), *map(str, gen.library_sources), "-lm"])
    return exe


def run_bench(exe, calls=1_000_000, batch=1000) -> dict:
    """Run a harness; returns ``{name: {"median_ns", "min_ns", "max_ns", "calls"}}``."""
    out = _run([str(exe), str(int(calls)), str(int(batch))]).stdout
    res = {}
    for line in out.splitlines():
        name, med, lo, hi, n = line.split()
        res[name] = {"median_ns": float(med), "min_ns": float(lo), "max_ns": float(hi), "calls": int(n)}
    return res
