"""Dependency-free C from the controller's CasADi Functions (``tscontrol codegen``).

Where things live (docs/codegen.md has the whole story):

* :mod:`tscontrol.codegen.generate`: :func:`generate` (CasADi output, typed wrapper,
  ``main.c``, ``Makefile``, ``params.toml``, ``manifest.json``), ports, banners,
  :func:`params_hash`;
* :mod:`tscontrol.codegen.postprocess`: the C text rewriting that makes CasADi's output
  compile under the strict flags (text in, text out);
* ``tscontrol/codegen/templates/``: the fixed C text, as real ``.c``/``.h``/``Makefile`` files;
* :mod:`tscontrol.codegen.build`: compiling, ``nm -u``, :class:`CFunction` (ctypes), the C
  bench harness; the compiler check is :func:`tscontrol._build.compiler`, shared with the
  simulators' JIT;
* :mod:`tscontrol.codegen.controller`: :func:`generate_controller`, the controller's C API
  and example.
"""

from tscontrol.codegen.build import (
    FORBIDDEN_SYMBOLS,
    CFunction,
    bench_harness_source,
    build_bench,
    compile_objects,
    compile_shared,
    compiler,
    relative_difference,
    run_bench,
    undefined_symbols,
)
from tscontrol.codegen.controller import generate_controller, sqtoc_decision_function
from tscontrol.codegen.generate import (
    CASADI_NAME,
    CFLAGS,
    CFLAGS_FLOAT,
    PREFIX,
    WRAPPER_NAME,
    FunctionInfo,
    GeneratedCode,
    Port,
    c_real_literal,
    generate,
    header_sizes,
    params_hash,
)
from tscontrol.codegen.postprocess import MATH_FUNCTIONS

__all__ = [
    "CASADI_NAME", "CFLAGS", "CFLAGS_FLOAT", "FORBIDDEN_SYMBOLS", "MATH_FUNCTIONS", "PREFIX", "WRAPPER_NAME",
    "CFunction", "FunctionInfo", "GeneratedCode", "Port", "bench_harness_source", "build_bench", "c_real_literal",
    "compile_objects", "compile_shared", "compiler", "generate", "generate_controller", "header_sizes",
    "params_hash", "relative_difference", "run_bench", "sqtoc_decision_function", "undefined_symbols",
]
