"""Dependency-free C from the controller's CasADi Functions.

:func:`generate` writes, into one folder,

* ``tscontrol_casadi.c/.h``: the functions, emitted by :class:`casadi.CodeGenerator`
  (``with_header``; no memory objects, no ``main``, no MEX): plain C99 that needs only
  ``<math.h>`` and works on caller-provided static arrays, so there is no ``malloc``,
  no ``printf`` and no file I/O;
* ``tscontrol_controller.h/.c``: a small wrapper with one ``struct`` of inputs and one of
  outputs per function, so that a caller writes ``tsc_sqtoc(&in, &out)`` and never
  meets CasADi's ``arg/res/iw/w/mem`` calling convention; the work arrays live in the
  wrapper as static arrays of exactly the sizes the functions report
  (``casadi.Function.sz_arg/sz_res/sz_iw/sz_w``);
* ``main.c`` (an example that calls the controller as a PWM interrupt would), a
  ``Makefile`` (strict warning flags, static and shared library, the example),
  ``params.toml`` (the parameters baked into the code) and ``manifest.json``.

Every generated file starts with a banner naming the tscontrol and CasADi versions, the
real type and the SHA-256 of the parameters (:func:`params_hash`); generation is
deterministic, so the same parameters give byte-identical files.

Post-processing of CasADi's output (``_postprocess``), so that the files compile with
``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic`` (and, for ``float``, also
``-Wdouble-promotion -Wfloat-conversion``) without switching any warning off:

* parameters that a generated function does not use (``iw``, ``w``, ``mem``, ...) are
  marked ``(void)name;`` at the top of its body (``-Wunused-parameter``);
* with ``float_type=True`` (CasADi option ``casadi_real: "float"``) every floating
  literal gets the suffix ``f`` and every ``<math.h>`` call its ``float`` variant
  (``sin`` -> ``sinf``, ``fmax`` -> ``fmaxf``, ...); CasADi itself writes double
  literals and double functions, which ``-Wfloat-conversion`` rejects.

Comments and string literals are left untouched.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from tscontrol import __version__
from tscontrol.errors import InputError, TscontrolError
from tscontrol.params import DrivePars

#: Base name of the CasADi-generated files (``tscontrol_casadi.c/.h``).
CASADI_NAME = "tscontrol_casadi"
#: Base name of the hand-written wrapper (``tscontrol_controller.c/.h``).
WRAPPER_NAME = "tscontrol_controller"
#: Prefix of every wrapper symbol.
PREFIX = "tsc_"

#: The strict flags the generated code is tested with.
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: Extra flags for the ``float`` variant.
CFLAGS_FLOAT = ("-Wdouble-promotion", "-Wfloat-conversion")

#: Symbols the generated objects must not reference (heap, stdio, files, process exit).
FORBIDDEN_SYMBOLS = frozenset(
    """malloc calloc realloc free aligned_alloc posix_memalign memalign valloc
    printf fprintf sprintf snprintf vprintf vfprintf vsprintf vsnprintf puts fputs putchar
    fputc putc fwrite fread fopen fdopen freopen fclose fflush fseek ftell rewind fgets
    fgetc getc scanf fscanf sscanf perror remove rename tmpfile open close read write
    exit abort atexit _exit system getenv""".split()
)

#: ``<math.h>`` functions and their ``float`` variants (C99 7.12).
_MATH_FUNCTIONS = (
    "acos asin atan atan2 cos sin tan acosh asinh atanh cosh sinh tanh exp exp2 expm1 "
    "frexp ldexp log log10 log1p log2 logb modf scalbn cbrt fabs hypot pow sqrt erf erfc "
    "lgamma tgamma ceil floor nearbyint rint round trunc fmod remainder copysign nextafter "
    "fdim fmax fmin fma"
).split()

_C_KEYWORDS = frozenset(
    """auto break case char const continue default do double else enum extern float for
    goto if inline int long register restrict return short signed sizeof static struct
    switch typedef union unsigned void volatile while _Bool _Complex _Imaginary""".split()
)


# ----------------------------------------------------------------------------- metadata
def params_hash(pars: DrivePars, config=None) -> str:
    """SHA-256 (hex) of the parameters (and an optional controller config) baked into the code.

    The hash is over canonical JSON (sorted keys, ``repr`` of every float), so it does
    not depend on dict order or on how the TOML file was written.
    """
    payload = {"drive": _canonical(pars.to_dict())}
    if config is not None:
        cfg = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config)
        payload["config"] = _canonical(cfg)
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _canonical(obj):
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_canonical(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return repr(float(obj))
    return str(obj)


@dataclass(frozen=True)
class Port:
    """One input or output of a generated function.

    ``field`` is its name in the wrapper struct; ``nnz`` the number of reals (the
    generator densifies every port, so ``nnz = rows * cols``, column-major).
    """

    name: str
    field: str
    rows: int
    cols: int

    @property
    def nnz(self) -> int:
        return self.rows * self.cols

    def c_decl(self, ctype: str = "tsc_real") -> str:
        return f"{ctype} {self.field};" if self.nnz == 1 else f"{ctype} {self.field}[{self.nnz}];"


@dataclass(frozen=True)
class FunctionInfo:
    """What the generated C of one function looks like and needs.

    Attributes
    ----------
    name : str
        The CasADi function name = the C symbol of the raw CasADi entry point.
    wrapper : str
        The wrapper's C function, ``tsc_<name>``; its structs are ``tsc_<name>_in`` and
        ``tsc_<name>_out``.
    inputs, outputs : tuple of Port
    sz_arg, sz_res, sz_iw, sz_w : int
        Work-array sizes, as ``casadi.Function.sz_*`` report them.
    """

    name: str
    wrapper: str
    inputs: tuple
    outputs: tuple
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int

    def signature(self) -> str:
        def fmt(ports):
            return ",".join(p.name + (f"[{p.rows}x{p.cols}]" if p.nnz > 1 else "") for p in ports)

        return f"{self.name}({fmt(self.inputs)})->({fmt(self.outputs)})"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["inputs"] = [dataclasses.asdict(p) for p in self.inputs]
        d["outputs"] = [dataclasses.asdict(p) for p in self.outputs]
        return d


@dataclass(frozen=True)
class GeneratedCode:
    """The result of :func:`generate`: paths, sizes and provenance.

    Attributes
    ----------
    out_dir : pathlib.Path
    source, header : pathlib.Path
        ``tscontrol_casadi.c/.h`` (CasADi output, post-processed).
    wrapper_source, wrapper_header : pathlib.Path
        ``tscontrol_controller.c/.h``.
    main, makefile, params_file, manifest : pathlib.Path or None
    functions : dict
        ``name -> FunctionInfo``, in generation order.
    float_type : bool
        Whether ``casadi_real`` is ``float``.
    params_hash, tscontrol_version, casadi_version : str
    """

    out_dir: Path
    source: Path
    header: Path
    wrapper_source: Path
    wrapper_header: Path
    main: Path | None
    makefile: Path | None
    params_file: Path | None
    manifest: Path | None
    functions: dict
    float_type: bool
    params_hash: str
    tscontrol_version: str = __version__
    casadi_version: str = ca.__version__
    defines: dict = field(default_factory=dict)
    notes: tuple = ()

    @property
    def real(self) -> str:
        return "float" if self.float_type else "double"

    @property
    def library_sources(self) -> tuple[Path, Path]:
        """The two C files that make the library (generated functions + wrapper)."""
        return (self.source, self.wrapper_source)

    @property
    def cflags(self) -> tuple[str, ...]:
        """The strict flags this variant is meant to compile warning-free with."""
        return CFLAGS + (CFLAGS_FLOAT if self.float_type else ())

    @property
    def files(self) -> list[Path]:
        return [
            p
            for p in (
                self.source,
                self.header,
                self.wrapper_source,
                self.wrapper_header,
                self.main,
                self.makefile,
                self.params_file,
                self.manifest,
            )
            if p is not None
        ]


# ---------------------------------------------------------------------------- generate
def generate(
    functions: Sequence[ca.Function],
    out_dir,
    pars: DrivePars,
    float_type: bool = False,
    *,
    config=None,
    defines: Mapping[str, float] | None = None,
    main_c: str | None = None,
    wrapper_extra: tuple[str, str] | None = None,
    casadi_int: str | None = None,
    description: str = "",
    notes: Sequence[str] = (),
) -> GeneratedCode:
    """Write dependency-free C for ``functions`` into ``out_dir``.

    Parameters
    ----------
    functions : sequence of casadi.Function
        SX or MX Functions with unique names (valid C identifiers not starting with
        ``tsc_``).  Sparse ports are densified (structural zeros become explicit zeros).
    out_dir : path-like
        Created if missing; files of the same names are overwritten.
    pars : DrivePars
        The parameters the functions were built with (they are baked into the code; the
        files record their hash and ``params.toml`` holds them).
    float_type : bool
        Generate with ``casadi_real = float`` (single precision, for FPUs without double).
    config : dataclass or mapping, optional
        Controller tuning, included in the hash.
    defines : mapping, optional
        Extra ``#define NAME value`` lines for the wrapper header (e.g. mode codes).
    main_c : str, optional
        Body of the example ``main.c`` (default: a generic one that calls every function
        once on zero inputs).
    wrapper_extra : (str, str), optional
        Extra C appended to the wrapper header and source (e.g. a controller API on top
        of the per-function wrappers).
    casadi_int : str, optional
        C type of ``casadi_int`` (CasADi's default ``long long int``, which
        ``casadi.external`` expects).
    description : str
        One line for the banners.

    Returns
    -------
    GeneratedCode
    """
    functions = list(functions)
    if not functions:
        raise InputError("codegen: no functions to generate")
    names = [f.name() for f in functions]
    if len(set(names)) != len(names):
        raise InputError(f"codegen: function names must be unique, got {names}")
    for n in names:
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", n) or n.startswith(PREFIX):
            raise InputError(f"codegen: function name {n!r} is not a usable C identifier")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    phash = params_hash(pars, config)
    real = "float" if float_type else "double"

    functions = [_densified(f) for f in functions]
    infos = {f.name(): _info(f) for f in functions}

    opts = {"with_header": True, "casadi_real": real, "verbose": False}
    if casadi_int:
        opts["casadi_int"] = casadi_int
    cg = ca.CodeGenerator(CASADI_NAME + ".c", opts)
    for f in functions:
        cg.add(f)
    cg.generate(str(out_dir) + "/")
    source = out_dir / f"{CASADI_NAME}.c"
    header = out_dir / f"{CASADI_NAME}.h"

    def banner(fname, what):
        return _banner(fname, what, real, phash, infos, description)

    # The wrapper allocates what casadi.Function reports; CasADi's C (locals instead of w
    # for SX) never needs more, which is checked here once and by tsc_check_work_sizes().
    c_sizes = header_sizes(header)
    for n, i in infos.items():
        need = c_sizes.get(n)
        if need is None or any(c > p for c, p in zip(need, (i.sz_arg, i.sz_res, i.sz_iw, i.sz_w))):
            raise TscontrolError(f"codegen: CasADi's C for {n} reports work sizes {need}, more than {i}")

    notes = list(notes)
    body = _postprocess(source.read_text(), float_type, notes)
    source.write_text(
        banner(source.name, "CasADi-generated functions (post-processed, see docs/codegen.md)")
        + "".join(f"/* note: {n} */\n" for n in notes if n.startswith("float:"))
        + body
    )
    header.write_text(
        banner(header.name, "declarations of the CasADi-generated functions")
        + _postprocess(header.read_text(), float_type)
    )

    defines = dict(defines or {})
    wh_text, wc_text = _wrapper(infos, real, defines, wrapper_extra)
    wrapper_header = out_dir / f"{WRAPPER_NAME}.h"
    wrapper_source = out_dir / f"{WRAPPER_NAME}.c"
    wrapper_header.write_text(banner(wrapper_header.name, "typed wrapper: structs in, structs out") + wh_text)
    wrapper_source.write_text(banner(wrapper_source.name, "typed wrapper around the CasADi entry points") + wc_text)

    main = out_dir / "main.c"
    main.write_text(banner(main.name, "example: the controller called from a PWM interrupt") + (main_c or _generic_main(infos)))
    makefile = out_dir / "Makefile"
    makefile.write_text(_makefile(real, phash, float_type, description))
    params_file = out_dir / "params.toml"
    params_file.write_text(
        f"# Drive parameters baked into the generated code (sha256 {phash} with the controller config)\n"
        + pars.to_toml()
    )
    manifest = out_dir / "manifest.json"
    manifest.write_text(
        json.dumps(
            {
                "tscontrol_version": __version__,
                "casadi_version": ca.__version__,
                "real": real,
                "params_sha256": phash,
                "hashed_config": _canonical(config) if config is not None else None,
                "description": description,
                "cflags": list(CFLAGS + (CFLAGS_FLOAT if float_type else ())),
                "functions": [i.to_dict() for i in infos.values()],
                "defines": defines,
            },
            indent=2,
        )
        + "\n"
    )
    return GeneratedCode(
        out_dir=out_dir,
        source=source,
        header=header,
        wrapper_source=wrapper_source,
        wrapper_header=wrapper_header,
        main=main,
        makefile=makefile,
        params_file=params_file,
        manifest=manifest,
        functions=infos,
        float_type=float_type,
        params_hash=phash,
        defines=defines,
        notes=tuple(notes),
    )


def _densified(f: ca.Function) -> ca.Function:
    """``f`` itself if every port is dense, else an equivalent Function with dense ports."""
    dense = all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and all(
        f.sparsity_out(i).is_dense() for i in range(f.n_out())
    )
    if dense:
        return f
    sym = ca.SX if f.is_a("SXFunction") else ca.MX
    ins = [sym.sym(f.name_in(i), *f.size_in(i)) for i in range(f.n_in())]
    outs = f.call([ca.project(x, f.sparsity_in(i)) for i, x in enumerate(ins)])
    return ca.Function(f.name(), ins, [ca.densify(o) for o in outs], f.name_in(), f.name_out())


def _c_ident(name: str, taken: set) -> str:
    s = re.sub(r"\W", "_", name)
    if not s or s[0].isdigit():
        s = "_" + s
    if s in _C_KEYWORDS:
        s += "_"
    base, k = s, 1
    while s in taken:
        k += 1
        s = f"{base}_{k}"
    taken.add(s)
    return s


def _info(f: ca.Function) -> FunctionInfo:
    taken_in, taken_out = set(), set()
    inputs = tuple(
        Port(f.name_in(i), _c_ident(f.name_in(i), taken_in), *f.size_in(i)) for i in range(f.n_in())
    )
    outputs = tuple(
        Port(f.name_out(i), _c_ident(f.name_out(i), taken_out), *f.size_out(i)) for i in range(f.n_out())
    )
    return FunctionInfo(
        name=f.name(),
        wrapper=PREFIX + f.name(),
        inputs=inputs,
        outputs=outputs,
        sz_arg=int(f.sz_arg()),
        sz_res=int(f.sz_res()),
        sz_iw=int(f.sz_iw()),
        sz_w=int(f.sz_w()),
    )


def _banner(fname, what, real, phash, infos, description, comment=("/*", " *", " */")) -> str:
    o, m, c = comment
    lines = [
        f"{o} {fname}: {what}.",
        f"{m} Generated by tscontrol {__version__} with CasADi {ca.__version__}; real type {real}.",
        f"{m} Parameters: sha256 {phash} (params.toml in this folder).",
    ]
    if description:
        lines.append(f"{m} {description}")
    lines.append(f"{m} Functions:")
    lines += [f"{m}   {i.signature()}" for i in infos.values()]
    lines.append(f"{m} Do not edit: regenerate with `tscontrol codegen`.")
    if c:
        lines.append(c)
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------ post-process
_TOKEN = re.compile(
    r"(?P<comment>/\*.*?\*/|//[^\n]*)"
    r"|(?P<string>\"(?:\\.|[^\"\\\n])*\"|'(?:\\.|[^'\\\n])*')"
    r"|(?P<number>(?<![\w.])(?:\d+\.\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)[fFlL]?(?![\w.]))"
    r"|(?P<ident>[A-Za-z_]\w*)",
    re.S,
)


FLT_MIN = 1.1754943508222875e-38  # smallest normal float
FLT_MAX = 3.4028234663852886e38


def _float_code(text: str, notes: list | None = None) -> str:
    """Suffix floating literals with ``f`` and call the float variants of ``<math.h>``.

    A nonzero literal below ``FLT_MIN`` in magnitude (a guard such as ``1e-300``, which
    would round to 0 in float and change what the guard does) becomes ``FLT_MIN``; one
    above ``FLT_MAX`` becomes ``FLT_MAX``.  Each such change is appended to ``notes``.
    """
    math = set(_MATH_FUNCTIONS)
    out = []
    pos = 0
    changed = {}
    for m in _TOKEN.finditer(text):
        out.append(text[pos : m.start()])
        tok = m.group(0)
        if m.group("number"):
            if tok[-1] in "lL":
                raise TscontrolError(f"codegen: long double literal {tok!r} in CasADi output")
            if tok[-1] in "fF":
                tok = tok[:-1]
            v = float(tok)
            if 0.0 < v < FLT_MIN:
                changed[tok] = "1.17549435e-38"
                tok = changed[tok]
            elif v > FLT_MAX:
                changed[tok] = "3.40282347e+38"
                tok = changed[tok]
            tok += "f"
        elif m.group("ident") and tok in math:
            rest = text[m.end() :].lstrip(" \t")
            if rest.startswith("("):
                tok += "f"
        out.append(tok)
        pos = m.end()
    out.append(text[pos:])
    if notes is not None:
        for a, b in changed.items():
            notes.append(f"float: the constant {a} is out of float range and was written as {b}f")
    return "".join(out)


_FUNC_DEF = re.compile(
    r"^(?:static\s+|CASADI_SYMBOL_EXPORT\s+|inline\s+)*[A-Za-z_][\w \t\*]*?\b(\w+)\(([^()]*)\)\s*\{",
    re.M,
)


def _matching_brace(text: str, i: int) -> int:
    """Index of the ``}`` matching the ``{`` at ``i`` (comments and strings skipped)."""
    depth = 0
    j = i
    n = len(text)
    while j < n:
        ch = text[j]
        if text.startswith("/*", j):
            j = text.index("*/", j) + 2
            continue
        if text.startswith("//", j):
            j = text.find("\n", j)
            j = n if j < 0 else j
            continue
        if ch in "\"'":
            k = j + 1
            while text[k] != ch:
                k += 2 if text[k] == "\\" else 1
            j = k + 1
            continue
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
            if depth == 0:
                return j
        j += 1
    raise TscontrolError("codegen: unbalanced braces in CasADi output")


def _mark_unused_parameters(text: str) -> str:
    """Insert ``(void)p;`` for every parameter a function definition never uses."""
    edits = []
    for m in _FUNC_DEF.finditer(text):
        params = m.group(2).strip()
        if not params or params == "void":
            continue
        names = []
        for p in params.split(","):
            ids = re.findall(r"[A-Za-z_]\w*", p)
            if ids:
                names.append(ids[-1])
        open_brace = m.end() - 1
        close = _matching_brace(text, open_brace)
        body = text[open_brace + 1 : close]
        body_code = re.sub(r"/\*.*?\*/", " ", body, flags=re.S)
        unused = [n for n in names if not re.search(rf"\b{re.escape(n)}\b", body_code)]
        if unused:
            edits.append((open_brace + 1, "\n" + "".join(f"  (void){n};\n" for n in unused)))
    for at, ins in reversed(edits):
        # keep a one-line body such as "{ }" readable: the insertion starts on a new line
        text = text[:at] + ins.rstrip("\n") + ("\n" if text[at] != "\n" else "") + text[at:]
    return text


def _postprocess(text: str, float_type: bool, notes: list | None = None) -> str:
    text = _mark_unused_parameters(text)
    if float_type:
        text = _float_code(text, notes)
    return text


# ----------------------------------------------------------------------------- wrapper
def _wrapper(infos: dict, real: str, defines: dict, extra) -> tuple[str, str]:
    guard = WRAPPER_NAME.upper() + "_H"
    h = [
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
        f"/* The real type of every input and output ({real}; must match casadi_real). */",
        f"typedef {real} tsc_real;",
        "",
        f'#define TSC_TSCONTROL_VERSION "{__version__}"',
        f'#define TSC_CASADI_VERSION "{ca.__version__}"',
        "",
    ]
    if defines:
        for k, v in defines.items():
            if not re.fullmatch(r"[A-Z][A-Z0-9_]*", k):
                raise InputError(f"codegen: define {k!r} is not an upper-case C identifier")
            h.append(f"#define {k} {_c_value(v)}")
        h.append("")
    h += [
        "/* Call once before the first step (takes CasADi's memory objects; never allocates).",
        "   Returns 0 on success. */",
        "int tsc_init(void);",
        "",
        "/* Check the static work arrays against the sizes the functions report at run time;",
        "   returns 0 if they fit, else the 1-based index of the first function that does not. */",
        "int tsc_check_work_sizes(void);",
        "",
    ]
    c = [
        f'#include "{WRAPPER_NAME}.h"',
        f'#include "{CASADI_NAME}.h"',
        "",
        "/* The wrapper's work arrays are static: one call at a time per function (an interrupt",
        "   must not preempt itself with the same function). */",
        "",
    ]
    for i in infos.values():
        n, w = i.name, i.wrapper
        up = w.upper()
        sizes = [f"  {p.c_decl()} /* {p.name}: {p.rows}x{p.cols} */" for p in i.inputs]
        h += [
            f"/* ---- {i.signature()} ---- */",
            f"#define {up}_SZ_ARG {i.sz_arg}",
            f"#define {up}_SZ_RES {i.sz_res}",
            f"#define {up}_SZ_IW {i.sz_iw}",
            f"#define {up}_SZ_W {i.sz_w}",
            "typedef struct {",
            *sizes,
            f"}} {w}_in;",
            "typedef struct {",
            *[f"  {p.c_decl()} /* {p.name}: {p.rows}x{p.cols} */" for p in i.outputs],
            f"}} {w}_out;",
            f"/* Evaluate {n}: reads *in, writes *out; returns 0 on success. */",
            f"int {w}(const {w}_in *in, {w}_out *out);",
            "",
        ]
        c += [
            f"/* {i.signature()} */",
            f"static const casadi_real *{w}_arg[{up}_SZ_ARG];",
            f"static casadi_real *{w}_res[{up}_SZ_RES];",
            # a zero-length array is not ISO C: keep one element when nothing is needed
            f"static casadi_int {w}_iw[{up}_SZ_IW > 0 ? {up}_SZ_IW : 1];",
            f"static casadi_real {w}_w[{up}_SZ_W > 0 ? {up}_SZ_W : 1];",
            f"static int {w}_mem = 0;",
            "",
            f"int {w}(const {w}_in *in, {w}_out *out) {{",
        ]
        for k, p in enumerate(i.inputs):
            c.append(f"  {w}_arg[{k}] = {'&' if p.nnz == 1 else ''}in->{p.field};")
        for k in range(len(i.inputs), i.sz_arg):
            c.append(f"  {w}_arg[{k}] = 0;")
        for k, p in enumerate(i.outputs):
            c.append(f"  {w}_res[{k}] = {'&' if p.nnz == 1 else ''}out->{p.field};")
        for k in range(len(i.outputs), i.sz_res):
            c.append(f"  {w}_res[{k}] = 0;")
        c += [f"  return {n}({w}_arg, {w}_res, {w}_iw, {w}_w, {w}_mem);", "}", ""]

    c += ["int tsc_init(void) {", "  int flag = 0;"]
    for i in infos.values():
        c += [
            f"  {i.name}_incref();",
            f"  {i.wrapper}_mem = {i.name}_checkout();",
            f"  if ({i.wrapper}_mem < 0) flag = 1;",
        ]
    c += ["  return flag;", "}", ""]
    c += ["int tsc_check_work_sizes(void) {", "  casadi_int a, r, iw, w;"]
    for k, i in enumerate(infos.values(), start=1):
        up = i.wrapper.upper()
        c += [
            f"  if ({i.name}_work(&a, &r, &iw, &w)) return {k};",
            f"  if (a > {up}_SZ_ARG || r > {up}_SZ_RES || iw > ({up}_SZ_IW > 0 ? {up}_SZ_IW : 1)"
            f" || w > ({up}_SZ_W > 0 ? {up}_SZ_W : 1)) return {k};",
        ]
    c += ["  return 0;", "}", ""]
    if extra:
        h.append(extra[0].rstrip() + "\n")
        c.append(extra[1].rstrip() + "\n")
    h += ["#ifdef __cplusplus", '} /* extern "C" */', "#endif", "", f"#endif /* {guard} */", ""]
    return "\n".join(h), "\n".join(c)


def _c_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return v
    raise InputError(f"codegen: cannot write {v!r} as a C constant")


def c_real_literal(v: float, float_type: bool) -> str:
    """A C literal of ``v`` in the generated real type (17 significant digits)."""
    s = f"{float(v):.17g}"
    if not re.search(r"[.eEn]", s):
        s += ".0"
    if s in ("inf", "-inf", "nan"):
        raise InputError(f"codegen: non-finite constant {v!r}")
    return s + ("f" if float_type else "")


def _generic_main(infos: dict) -> str:
    lines = [
        "#include <stdio.h>",
        f'#include "{WRAPPER_NAME}.h"',
        "",
        "/* Calls every generated function once on zero inputs and prints the first output. */",
        "int main(void) {",
        "  int flag = tsc_init() || tsc_check_work_sizes();",
    ]
    for i in infos.values():
        w = i.wrapper
        first = i.outputs[0]
        ref = f"out_{i.name}.{first.field}" + ("" if first.nnz == 1 else "[0]")
        lines += [
            "  {",
            f"    static {w}_in in_{i.name};",
            f"    static {w}_out out_{i.name};",
            f"    flag |= {w}(&in_{i.name}, &out_{i.name});",
            f'    printf("{i.name}: {first.name}[0] = %g\\n", (double){ref});',
            "  }",
        ]
    lines += ["  return flag;", "}", ""]
    return "\n".join(lines)


def _makefile(real, phash, float_type, description) -> str:
    flags = " ".join(CFLAGS + (CFLAGS_FLOAT if float_type else ()))
    head = _banner(
        "Makefile", "build the generated controller", real, phash, {}, description, comment=("#", "#", "")
    )
    head = "\n".join(l for l in head.splitlines() if "Functions:" not in l) + "\n"
    return head + f"""
CC = cc
CFLAGS = {flags}
LDLIBS = -lm
AR = ar

LIB_SRC = {CASADI_NAME}.c {WRAPPER_NAME}.c
LIB_OBJ = $(LIB_SRC:.c=.o)

all: example libtscontrol.a

{CASADI_NAME}.o: {CASADI_NAME}.c {CASADI_NAME}.h
{WRAPPER_NAME}.o: {WRAPPER_NAME}.c {WRAPPER_NAME}.h {CASADI_NAME}.h
main.o: main.c {WRAPPER_NAME}.h

libtscontrol.a: $(LIB_OBJ)
\t$(AR) rcs $@ $(LIB_OBJ)

# Shared library (for loading from Python with ctypes or casadi.external).
libtscontrol.so: $(LIB_SRC) {CASADI_NAME}.h {WRAPPER_NAME}.h
\t$(CC) $(CFLAGS) -fPIC -shared -o $@ $(LIB_SRC) $(LDLIBS)

example: main.o libtscontrol.a
\t$(CC) $(CFLAGS) -o $@ main.o libtscontrol.a $(LDLIBS)

run: example
\t./example

clean:
\trm -f *.o libtscontrol.a libtscontrol.so example

.PHONY: all run clean
"""


# ----------------------------------------------------------------- compile / load / nm
def compiler() -> str | None:
    """The C compiler used by the helpers below (``gcc``, else ``cc``), or None."""
    return shutil.which("gcc") or shutil.which("cc")


def _run(cmd, cwd=None):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise TscontrolError(f"command failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stderr}")
    return proc


def compile_objects(gen: GeneratedCode, build_dir=None, extra_flags=()) -> list[Path]:
    """Compile the library sources to object files with the strict flags; returns their paths.

    Raises :class:`~tscontrol.errors.TscontrolError` with the compiler's messages on any
    warning (``-Werror``) or error.
    """
    cc = compiler()
    if cc is None:
        raise TscontrolError("no C compiler (gcc or cc) on PATH")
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
    cc = compiler()
    if cc is None:
        raise TscontrolError("no C compiler (gcc or cc) on PATH")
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


def header_sizes(header) -> dict:
    """``{name: (sz_arg, sz_res, sz_iw, sz_w)}`` parsed from ``#define <name>_SZ_*`` lines."""
    text = Path(header).read_text()
    found = {}
    for m in re.finditer(r"#define\s+(\w+)_SZ_(ARG|RES|IW|W)\s+(\d+)", text):
        found.setdefault(m.group(1), {})[m.group(2)] = int(m.group(3))
    return {k: (v.get("ARG"), v.get("RES"), v.get("IW"), v.get("W")) for k, v in found.items()}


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
    """
    fl = gen.float_type
    lines = [
        "#define _POSIX_C_SOURCE 199309L",
        "#include <stdio.h>",
        "#include <stdlib.h>",
        "#include <time.h>",
        f'#include "{WRAPPER_NAME}.h"',
        "",
        "#define MAX_BATCHES 100000",
        "static double batch_ns[MAX_BATCHES];",
        "static volatile double sink;",
        "",
        "static double now_ns(void) {",
        "  struct timespec t;",
        "  clock_gettime(CLOCK_MONOTONIC, &t);",
        "  return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;",
        "}",
        "",
        "static int cmp_double(const void *a, const void *b) {",
        "  double x = *(const double *)a, y = *(const double *)b;",
        "  return (x > y) - (x < y);",
        "}",
        "",
        "static void report(const char *name, long nb, long calls) {",
        "  qsort(batch_ns, (size_t)nb, sizeof(double), cmp_double);",
        '  printf("%s %.3f %.3f %.3f %ld\\n", name, batch_ns[nb / 2], batch_ns[0], batch_ns[nb - 1], calls);',
        "}",
        "",
    ]
    body = []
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
                lits = [c_real_literal(x, fl) for x in v]
                fields.append(lits[0] if port.nnz == 1 else "{" + ", ".join(lits) + "}")
            inits.append("  {" + ", ".join(fields) + "}")
        first = info.outputs[0]
        ref = f"out_{name}.{first.field}" + ("" if first.nnz == 1 else "[0]")
        lines += [
            f"static const {w}_in in_{name}[{k}] = {{",
            ",\n".join(inits),
            "};",
            f"static {w}_out out_{name};",
            "",
        ]
        body += [
            "  {",
            "    long b, i, j = 0;",
            f"    for (i = 0; i < batch; ++i) {{ {w}(&in_{name}[i % {k}], &out_{name}); }}  /* warm-up */",
            "    for (b = 0; b < nb; ++b) {",
            "      double t0 = now_ns();",
            "      for (i = 0; i < batch; ++i) {",
            f"        {w}(&in_{name}[j], &out_{name});",
            f"        if (++j == {k}) j = 0;",
            "      }",
            "      batch_ns[b] = (now_ns() - t0) / (double)batch;",
            f"      sink += (double){ref};",
            "    }",
            f'    report("{name}", nb, nb * batch);',
            "  }",
        ]
    lines += [
        "int main(int argc, char **argv) {",
        "  long calls = argc > 1 ? atol(argv[1]) : 1000000L;",
        "  long batch = argc > 2 ? atol(argv[2]) : 1000L;",
        "  long nb;",
        "  if (batch < 1) batch = 1;",
        "  nb = calls / batch;",
        "  if (nb < 1) nb = 1;",
        "  if (nb > MAX_BATCHES) nb = MAX_BATCHES;",
        "  if (tsc_init() || tsc_check_work_sizes()) return 1;",
        *body,
        "  return 0;",
        "}",
        "",
    ]
    return "\n".join(lines)


def build_bench(gen: GeneratedCode, samples, build_dir=None, opt="-O2") -> Path:
    """Write and compile the harness of :func:`bench_harness_source`; returns the executable."""
    cc = compiler()
    if cc is None:
        raise TscontrolError("no C compiler (gcc or cc) on PATH")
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


# ------------------------------------------------------------- the controller's C code
def generate_controller(
    pars: DrivePars,
    out_dir,
    float_type: bool = False,
    *,
    sqtoc_config=None,
    controller_config=None,
    sqtoc_all_outputs: bool = False,
) -> GeneratedCode:
    """``tscontrol codegen``: C for (a) the SQTOC + LQR decision and (b) the whole controller step.

    (a) is :func:`tscontrol.control.sqtoc.sqtoc_function`, (b)
    :func:`tscontrol.control.controller.controller_step_function`, both built for
    ``pars`` (the SQTOC inside (b) with ``controller_config.sqtoc``).  The wrapper header
    gets, besides the per-function structs ``tsc_sqtoc_in/out`` and
    ``tsc_controller_step_in/out``:

    * ``TSC_SQTOC_MODE_<NAME>``: the mode codes of ``tscontrol.control.sqtoc.MODES``;
    * ``TSC_MEM_<LABEL>``, ``TSC_DIAG_<LABEL>``: indices into the memory and diagnostics
      vectors, ``TSC_N_MEM``, ``TSC_N_DIAG``, ``TSC_CONTROL_TORQUE/SPEED``;
    * ``tsc_controller``: one controller instance (its memory), with
      ``tsc_controller_init()`` (the Python ``Controller``'s initial memory, baked in) and
      ``tsc_controller_isr()``: measurements in, duty cycles out, memory kept.
    """
    try:
        from tscontrol.control import sqtoc as sq
    except ImportError as exc:  # pragma: no cover - only before the SQTOC module exists
        raise TscontrolError(f"codegen: the SQTOC function is not available ({exc})") from None
    fa = sqtoc_decision_function(pars, sqtoc_config, all_outputs=sqtoc_all_outputs)
    functions = [fa]
    defines = {f"TSC_SQTOC_MODE_{_upper_ident(k)}": int(v) for k, v in sq.MODES.items()}
    notes = []
    extra = None
    try:
        from tscontrol.control import controller as ctl
    except ImportError as exc:  # pragma: no cover - only before the controller module exists
        notes.append(f"(b) controller step not generated: tscontrol.control.controller is not available ({exc})")
        ctl = None
    if ctl is not None:
        cfg = controller_config or ctl.ControllerConfig()
        fb = ctl.controller_step_function(pars, cfg)
        functions.append(fb)
        mem0 = np.asarray(ctl.initial_memory(pars, cfg), float).ravel()
        defines.update(
            {
                "TSC_CONTROL_TORQUE": int(ctl.MODE_TORQUE),
                "TSC_CONTROL_SPEED": int(ctl.MODE_SPEED),
                "TSC_N_MEM": int(ctl.N_MEM),
                "TSC_N_DIAG": len(ctl.DIAG_LABELS),
            }
        )
        defines.update({f"TSC_MEM_{_upper_ident(k)}": i for i, k in enumerate(ctl.MEM_LABELS)})
        defines.update({f"TSC_DIAG_{_upper_ident(k)}": i for i, k in enumerate(ctl.DIAG_LABELS)})
        from tscontrol.control import safety as _safety

        defines.update({f"TSC_FAULT_{_upper_ident(k)}": int(v) for k, v in _safety.FAULT_BITS.items()})
        defines["TSC_FAULT_LATCHED"] = int(_safety.LATCHED_BITS)
        extra = _controller_api(_info(fb), mem0, float_type)
    # the hash covers the tuning actually used (defaults resolved), not just "default"
    sq_cfg = sqtoc_config if sqtoc_config is not None else getattr(sq, "SQTOCConfig", lambda: None)()
    config = {
        "sqtoc": _config_dict(sq_cfg),
        "controller": _config_dict((controller_config or ctl.ControllerConfig()) if ctl is not None else None),
        "sqtoc_all_outputs": bool(sqtoc_all_outputs),
    }
    infos = {f.name(): _info(f) for f in functions}
    if ctl is not None:
        main_c = _controller_main(infos, float_type, pars)
        description = "(a) SQTOC + LQR decision; (b) the whole controller step of one period"
    else:
        main_c = _sqtoc_main(infos["sqtoc"], float_type)
        description = "(a) SQTOC + LQR decision"
    return generate(
        functions,
        out_dir,
        pars,
        float_type,
        config=config,
        defines=defines,
        main_c=main_c,
        wrapper_extra=extra,
        description=description,
        notes=notes,
    )


def sqtoc_decision_function(pars: DrivePars, config=None, all_outputs: bool = False) -> ca.Function:
    """(a) as generated: ``sqtoc(x, d, x3_ref, lqr_prev, omega_m) -> (T_e_ref, mode, lqr_active)``.

    The SQTOC Function with only the decision outputs (``all_outputs=True`` keeps the
    predictions and diagnostics too), after common-subexpression elimination
    (``casadi.cse``): the same expressions as ``sqtoc_function``'s first three outputs,
    without the work for the predictions nobody reads.
    """
    from tscontrol.control import sqtoc as sq

    f = sq.sqtoc_function(pars, config) if config is not None else sq.sqtoc_function(pars)
    if all_outputs:
        return f
    ins = [f.sx_in(i) for i in range(f.n_in())] if f.is_a("SXFunction") else [f.mx_in(i) for i in range(f.n_in())]
    n = 3
    if [f.name_out(i) for i in range(n)] != ["T_e_ref", "mode", "lqr_active"]:
        raise TscontrolError(f"codegen: unexpected SQTOC outputs {f.name_out()}")
    outs = f.call(ins)[:n]
    return ca.Function(f.name(), ins, ca.cse(outs), f.name_in(), f.name_out()[:n])


def _upper_ident(name) -> str:
    return re.sub(r"\W", "_", str(name)).upper()


def _config_dict(cfg):
    if cfg is None:
        return None
    if dataclasses.is_dataclass(cfg):
        out = {}
        for f in dataclasses.fields(cfg):
            v = getattr(cfg, f.name)
            if isinstance(v, ca.Function):
                v = f"casadi.Function {v.name()}: {v.n_instructions()} instructions"
            elif dataclasses.is_dataclass(v):
                v = _config_dict(v)
            out[f.name] = v
        return out
    if isinstance(cfg, Mapping):
        return dict(cfg)
    return repr(cfg)


def _port(info: FunctionInfo, name: str, outputs=False) -> Port:
    for p in info.outputs if outputs else info.inputs:
        if p.name == name:
            return p
    raise TscontrolError(f"codegen: {info.name} has no {'output' if outputs else 'input'} {name!r}")


def _sqtoc_main(info: FunctionInfo, float_type: bool) -> str:
    lit = lambda v: c_real_literal(v, float_type)  # noqa: E731
    x = _port(info, "x")
    for n in ("d", "x3_ref", "lqr_prev", "omega_m"):
        _port(info, n)
    for n in ("T_e_ref", "mode", "lqr_active"):
        _port(info, n, outputs=True)
    return f"""#include <stdio.h>
#include "{WRAPPER_NAME}.h"

/* What the drive firmware provides: the estimated abstract state (eq. (9)), load and
   reference.  Here: fixed stand-ins. */
static volatile tsc_real x_hat[{x.nnz}] = {{{lit(0)}, {lit(0)}, {lit(0)}, {lit(0)}}};
static volatile tsc_real load_hat = {lit(0)};
static volatile tsc_real x3_reference = {lit(-7.3)};
static volatile tsc_real omega_m_hat = {lit(0)};

/* Set by the "interrupt": the torque reference for the inner current loop. */
static volatile tsc_real torque_reference;
static volatile int mode;

static tsc_sqtoc_in sq_in;    /* static: nothing on the interrupt's stack */
static tsc_sqtoc_out sq_out;

/* Called once per control period h by the PWM interrupt. */
void pwm_period_isr(void) {{
  int k;
  for (k = 0; k < {x.nnz}; ++k) sq_in.x[k] = x_hat[k];
  sq_in.d = load_hat;
  sq_in.x3_ref = x3_reference;
  sq_in.omega_m = omega_m_hat;
  if (tsc_sqtoc(&sq_in, &sq_out) != 0) return;   /* keep the previous reference */
  sq_in.lqr_prev = sq_out.lqr_active;              /* the LQR latch is the caller's state */
  torque_reference = sq_out.T_e_ref;
  mode = (int)sq_out.mode;
}}

int main(void) {{
  int n;
  if (tsc_init() != 0 || tsc_check_work_sizes() != 0) return 1;
  for (n = 0; n < 10; ++n) pwm_period_isr();     /* stands in for ten interrupts */
  printf("T_e_ref = %.6f Nm, mode = %d\\n", (double)torque_reference, mode);
  return 0;
}}
"""


def _controller_api(info: FunctionInfo, mem0: np.ndarray, float_type: bool) -> tuple[str, str]:
    """The ``tsc_controller`` layer on top of ``tsc_controller_step`` (header, source)."""
    mem = _port(info, "mem")
    duty = _port(info, "duty", outputs=True)
    mem_next = _port(info, "mem_next", outputs=True)
    diag = _port(info, "diag", outputs=True)
    i_abc = _port(info, "i_abc")
    tick = _port(info, "tick")
    seq = _port(info, "sample_seq")
    for n in ("theta_enc", "v_dc", "ref", "mode", "tick", "sample_seq"):
        if _port(info, n).nnz != 1:
            raise TscontrolError(f"codegen: controller_step input {n!r} is not a scalar")
    if mem0.size != mem.nnz or mem_next.nnz != mem.nnz or duty.nnz != 3 or i_abc.nnz != 3:
        raise TscontrolError("codegen: controller_step ports do not have the expected sizes")
    lits = [c_real_literal(v, float_type) for v in mem0]
    rows = ",\n".join("  " + ", ".join(lits[k : k + 4]) for k in range(0, len(lits), 4))
    h = f"""/* ---- the controller as an object: memory kept between periods ---- */
typedef struct {{
  tsc_real mem[{mem.nnz}];   /* memory vector, indices TSC_MEM_* */
  tsc_real diag[{diag.nnz}];  /* diagnostics of the last period, indices TSC_DIAG_* */
}} tsc_controller;

/* The initial memory of the Python Controller (drive at rest, angle unknown). */
extern const tsc_real tsc_controller_mem_init[{mem.nnz}];

/* Reset c to tsc_controller_mem_init. */
void tsc_controller_init(tsc_controller *c);

/* One control period, to be called from the PWM interrupt at the sampling instant.
   i_abc: phase currents [A] (with two sensors pass i_c = -i_a - i_b); theta_enc: the
   encoder's mechanical angle [rad]; v_dc: dc-link voltage [V]; ref: T_s reference [Nm]
   (mode TSC_CONTROL_TORQUE) or load-speed reference [rad/s el.] (TSC_CONTROL_SPEED).
   Writes the three duty cycles in [0, 1] for the NEXT period into duty and updates
   c->mem and c->diag.  Returns 0 on success; on failure c and duty are unchanged.
   The period counter and the sample number advance by one per call here (the missed-period
   and stale-sample checks then never fire): a rig passes its own with tsc_controller_isr_timed. */
int tsc_controller_isr(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                       tsc_real v_dc, tsc_real ref, int mode, tsc_real duty[3]);

/* As tsc_controller_isr, with tick = the PWM timer's period counter and sample_seq = the
   ADC/encoder conversion number, both modulo 2^16 (only the low 16 bits are used).  A tick
   that is not the previous one + 1 is a missed period, a sample_seq equal to the previous
   one a stale sample: the controller applies the safe state (docs/safety.md). */
int tsc_controller_isr_timed(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                             tsc_real v_dc, tsc_real ref, int mode, unsigned int tick,
                             unsigned int sample_seq, tsc_real duty[3]);

/* The fault bits of the last period (TSC_FAULT_*; 0: healthy) and the safe state (1: the
   duty cycles are the zero vector 0.5, 0.5, 0.5). */
unsigned int tsc_controller_fault(const tsc_controller *c);
int tsc_controller_safe_state(const tsc_controller *c);
"""
    c = f"""/* ---- the controller as an object ---- */
const tsc_real tsc_controller_mem_init[{mem.nnz}] = {{
{rows}
}};

void tsc_controller_init(tsc_controller *c) {{
  int k;
  for (k = 0; k < {mem.nnz}; ++k) c->mem[k] = tsc_controller_mem_init[k];
  for (k = 0; k < {diag.nnz}; ++k) c->diag[k] = 0;
}}

static tsc_controller_step_in tsc_isr_in;
static tsc_controller_step_out tsc_isr_out;

static unsigned int tsc_next_counter(tsc_real last) {{
  return last >= 0 ? ((unsigned int)last + 1u) & 0xFFFFu : 0u;
}}

int tsc_controller_isr(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                       tsc_real v_dc, tsc_real ref, int mode, tsc_real duty[3]) {{
  return tsc_controller_isr_timed(c, i_abc, theta_enc, v_dc, ref, mode,
                                  tsc_next_counter(c->mem[TSC_MEM_LAST_TICK]),
                                  tsc_next_counter(c->mem[TSC_MEM_LAST_SEQ]), duty);
}}

unsigned int tsc_controller_fault(const tsc_controller *c) {{
  return (unsigned int)c->diag[TSC_DIAG_FAULT_FLAGS];
}}

int tsc_controller_safe_state(const tsc_controller *c) {{
  return c->diag[TSC_DIAG_SAFE_STATE] > {c_real_literal(0.5, float_type)};
}}

int tsc_controller_isr_timed(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                             tsc_real v_dc, tsc_real ref, int mode, unsigned int tick,
                             unsigned int sample_seq, tsc_real duty[3]) {{
  int k, flag;
  for (k = 0; k < 3; ++k) tsc_isr_in.{i_abc.field}[k] = i_abc[k];
  tsc_isr_in.theta_enc = theta_enc;
  tsc_isr_in.v_dc = v_dc;
  tsc_isr_in.ref = ref;
  tsc_isr_in.mode = (tsc_real)mode;
  tsc_isr_in.{tick.field} = (tsc_real)(tick & 0xFFFFu);
  tsc_isr_in.{seq.field} = (tsc_real)(sample_seq & 0xFFFFu);
  for (k = 0; k < {mem.nnz}; ++k) tsc_isr_in.{mem.field}[k] = c->mem[k];
  flag = tsc_controller_step(&tsc_isr_in, &tsc_isr_out);
  if (flag) return flag;
  for (k = 0; k < {mem.nnz}; ++k) c->mem[k] = tsc_isr_out.{mem_next.field}[k];
  for (k = 0; k < {diag.nnz}; ++k) c->diag[k] = tsc_isr_out.{diag.field}[k];
  for (k = 0; k < 3; ++k) duty[k] = tsc_isr_out.{duty.field}[k];
  return 0;
}}
"""
    return h, c


def _controller_main(infos: dict, float_type: bool, pars: DrivePars) -> str:
    lit = lambda v: c_real_literal(v, float_type)  # noqa: E731
    return f"""#include <stdio.h>
#include "{WRAPPER_NAME}.h"

/* Stand-ins for the drive's peripherals: ADC results, encoder, PWM compare registers. */
static volatile tsc_real adc_i_abc[3];            /* phase currents [A] */
static volatile tsc_real adc_v_dc = {lit(pars.v_dc)};       /* dc-link voltage [V] */
static volatile tsc_real encoder_theta;            /* mechanical angle [rad] */
static volatile tsc_real pwm_duty_shadow[3];       /* loaded at the next period boundary */
static volatile tsc_real torque_reference = {lit(-7.3)};  /* T_s reference [Nm] */
static volatile unsigned int pwm_period_counter;   /* the PWM timer's period count (16 bits) */
static volatile unsigned int adc_sequence;         /* the ADC's conversion number (16 bits) */

static tsc_controller ctrl;   /* static: nothing on the interrupt's stack */

/* The PWM interrupt, once per period h = {pars.h:g} s, at the centre of the zero vector. */
void pwm_period_isr(void) {{
  tsc_real i_abc[3], duty[3];
  int k;
  for (k = 0; k < 3; ++k) i_abc[k] = adc_i_abc[k];
  pwm_period_counter = (pwm_period_counter + 1u) & 0xFFFFu;   /* stands in for the timer */
  adc_sequence = (adc_sequence + 1u) & 0xFFFFu;               /* and for the ADC */
  if (tsc_controller_isr_timed(&ctrl, i_abc, encoder_theta, adc_v_dc, torque_reference,
                               TSC_CONTROL_TORQUE, pwm_period_counter, adc_sequence, duty) != 0) {{
    for (k = 0; k < 3; ++k) pwm_duty_shadow[k] = {lit(0.5)};  /* zero voltage on failure */
    return;
  }}
  for (k = 0; k < 3; ++k) pwm_duty_shadow[k] = duty[k];
}}

int main(void) {{
  int n;
  if (tsc_init() != 0 || tsc_check_work_sizes() != 0) return 1;
  tsc_controller_init(&ctrl);
  for (n = 0; n < 100; ++n) pwm_period_isr();   /* stands in for 100 interrupts */
  printf("duty = %.6f %.6f %.6f, T_e_ref = %.4f Nm, SQTOC mode = %d, fault bits = %u, safe state = %d\\n",
         (double)pwm_duty_shadow[0], (double)pwm_duty_shadow[1], (double)pwm_duty_shadow[2],
         (double)ctrl.diag[TSC_DIAG_T_E_REF], (int)ctrl.diag[TSC_DIAG_SQTOC_MODE],
         tsc_controller_fault(&ctrl), tsc_controller_safe_state(&ctrl));
  return 0;
}}
"""


# --------------------------------------------------------- closed loop with any controller
def drive_closed_loop(pars: DrivePars, controller_step, X0, U, plant_config=None, plant_pars=None) -> dict:
    """Run the drive loop of :mod:`tscontrol.sim.drive_loop` period by period in Python,
    with ``controller_step`` in place of the controller.

    ``controller_step(i_abc, theta_enc, v_dc, ref, mode, mem, tick, sample_seq) -> (duty,
    mem_next, diag)``
    may be the CasADi ``controller_step`` Function, ``casadi.external`` of the compiled
    library, or a :class:`CFunction` (float).  ``X0`` and ``U`` are exactly what
    :class:`~tscontrol.sim.drive_loop.DriveLoop` takes (loop state ``[x_plant (6),
    duty_loaded (3), mem]`` and rows of :data:`~tscontrol.sim.drive_loop.U_LABELS`, faults
    included, or their first seven columns),
    so the trajectory can be compared with ``DriveLoop.run``.

    Returns a dict of arrays: ``x`` (N+1, 6) plant states, ``duty`` (N, 3) duty cycles
    computed, ``mem`` (N+1, n_mem), ``diag`` (N, n_diag), and the controller's inputs
    ``inputs`` (list of N tuples) for replaying them (e.g. in a C benchmark).
    """
    from tscontrol.sim.plants import DrivePlant, plant_parameter_vector

    plant = DrivePlant(pars, plant_config)
    pp = plant_parameter_vector(plant_pars or pars)
    from tscontrol.sim.drive_loop import complete_inputs

    X0 = np.asarray(X0, float).ravel()
    U = complete_inputs(U)
    x, duty_loaded, mem = X0[0:6].copy(), X0[6:9].copy(), X0[9:].copy()
    xs, duties, mems, diags, inputs = [x.copy()], [], [mem.copy()], [], []
    for k in range(U.shape[0]):
        T_l, v_dc, noise, ref, mode = U[k, 0], U[k, 1], U[k, 2:5], U[k, 5], U[k, 6]
        tick, seq, theta_err, v_dc_err, skip = U[k, 7], U[k, 8], U[k, 9], U[k, 10], U[k, 11] > 0.5
        i_abc, theta = plant.measure(x, noise, pp)
        i_abc = np.asarray(i_abc, float).ravel()
        theta = float(theta) + float(theta_err)
        v_meas = float(v_dc) + float(v_dc_err)
        inputs.append((i_abc, theta, v_meas, float(ref), float(mode), mem.copy(), float(tick), float(seq)))
        duty, mem_next, diag = controller_step(i_abc, theta, v_meas, float(ref), float(mode), mem, float(tick),
                                               float(seq))
        x_next, _, _ = plant.step(x, duty_loaded, float(v_dc), float(T_l), pp)
        x = np.asarray(x_next, float).ravel()
        if not skip:  # an overrun: the results never arrive (see tscontrol.sim.drive_loop)
            duty_loaded = np.asarray(duty, float).ravel()
            mem = np.asarray(mem_next, float).ravel()
        xs.append(x.copy())
        duties.append(duty_loaded.copy())
        mems.append(mem.copy())
        diags.append(np.asarray(diag, float).ravel())
    return {
        "x": np.array(xs),
        "duty": np.array(duties),
        "mem": np.array(mems),
        "diag": np.array(diags),
        "inputs": inputs,
    }


# ------------------------------------------------------------------- SQTOC test inputs
def sqtoc_samples(pars: DrivePars, n: int, rng) -> list[np.ndarray]:
    """``n`` random inputs ``[x (4, n), d, x3_ref, lqr_prev, omega_m (1, n)]`` of the SQTOC.

    A mixture meant to reach every mode: a quarter each of

    * states near the steady state of the reference (the LQR region and its edge), with
      the LQR latch on or off;
    * states on or near the Gamma curve of the reference (the switching surface);
    * the starts of the shared step cases (:mod:`tscontrol.cases`): steady states and
      oscillating shafts far from the reference;
    * a wide box (every state up to twice its natural range, also off the invariant).

    References are reachable for the load (eq. (14)), ``omega_m`` within +-2 pi 50 rad/s.
    """
    from tscontrol.models import abstract_model, gamma_curve

    a = pars.abstract
    am = abstract_model(pars)
    gc = gamma_curve(pars)
    scale = np.array([a.x0_hat, a.r, a.r, a.x0_hat / a.sigma])
    d = rng.uniform(-3.0, 3.0, n)
    lo_hi = np.array([a.reachable_range(float(di)) for di in d])
    x3_ref = lo_hi[:, 0] + (0.02 + 0.96 * rng.uniform(0, 1, n)) * (lo_hi[:, 1] - lo_hi[:, 0])
    x_ss = np.asarray(am.steady_state.map(n)(x3_ref[None, :], d[None, :]))
    X = np.zeros((4, n))
    kind = np.arange(n) % 4
    # near the steady state: 0.1 % to 20 % of each range, log-uniform
    k0 = kind == 0
    mag = 10 ** rng.uniform(-3, np.log10(0.2), k0.sum())
    X[:, k0] = x_ss[:, k0] + scale[:, None] * mag * rng.normal(size=(4, k0.sum()))
    # on / near Gamma
    k1 = kind == 1
    x2 = rng.uniform(-1.5 * a.r, 1.5 * a.r, k1.sum())
    g, _ = gc.point.map(int(k1.sum()))(x2[None, :], x3_ref[None, k1], d[None, k1])
    g = np.asarray(g)
    X[:, k1] = g + scale[:, None] * 10 ** rng.uniform(-4, -1, k1.sum()) * rng.normal(size=(4, k1.sum()))
    # starts of the shared cases
    k2 = kind == 2
    from tscontrol.cases import make_case

    seeds = rng.integers(0, 2**31, k2.sum())
    cases = [make_case(pars, int(s), 0) for s in seeds]
    X[:, k2] = np.array([c.x_init for c in cases]).T
    x3_ref[k2] = [c.x3_ref for c in cases]
    d[k2] = [c.d for c in cases]
    # wide box
    k3 = kind == 3
    X[:, k3] = scale[:, None] * rng.uniform(-2, 2, (4, k3.sum()))
    lqr_prev = (rng.uniform(0, 1, n) < 0.5).astype(float)
    omega_m = rng.uniform(-2 * np.pi * 50, 2 * np.pi * 50, n)
    return [X, d[None, :], x3_ref[None, :], lqr_prev[None, :], omega_m[None, :]]
