"""Dependency-free C from CasADi Functions: generation, ports and banners.

:func:`generate` writes, into one folder,

* ``tscontrol_casadi.c/.h``: the functions, emitted by :class:`casadi.CodeGenerator`
  (``with_header``; no memory objects, no ``main``, no MEX): plain C99 that needs only
  ``<math.h>`` and works on caller-provided static arrays, so there is no ``malloc``,
  no ``printf`` and no file I/O; post-processed by :mod:`tscontrol.codegen.postprocess`;
* ``tscontrol_controller.h/.c``: a small wrapper with one ``struct`` of inputs and one of
  outputs per function, so that a caller writes ``tsc_sqtoc(&in, &out)`` and never
  meets CasADi's ``arg/res/iw/w/mem`` calling convention; the work arrays live in the
  wrapper as static arrays of exactly the sizes the functions report
  (``casadi.Function.sz_arg/sz_res/sz_iw/sz_w``);
* ``main.c`` (an example that calls the controller as a PWM interrupt would), a
  ``Makefile`` (strict warning flags, static and shared library, the example),
  ``params.toml`` (the parameters baked into the code) and ``manifest.json``.

The fixed C text lives in ``tscontrol/codegen/templates/`` (:mod:`tscontrol.codegen._templates`);
only the parts that follow from the ports (struct fields, argument pointers) are written here.

Every generated file starts with a banner naming the tscontrol and CasADi versions, the
real type and the SHA-256 of the parameters (:func:`params_hash`); generation is
deterministic, so the same parameters give byte-identical files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from tscontrol import __version__
from tscontrol.codegen._templates import render
from tscontrol.codegen.postprocess import postprocess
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


def header_sizes(header) -> dict:
    """``{name: (sz_arg, sz_res, sz_iw, sz_w)}`` parsed from ``#define <name>_SZ_*`` lines."""
    text = Path(header).read_text()
    found = {}
    for m in re.finditer(r"#define\s+(\w+)_SZ_(ARG|RES|IW|W)\s+(\d+)", text):
        found.setdefault(m.group(1), {})[m.group(2)] = int(m.group(3))
    return {k: (v.get("ARG"), v.get("RES"), v.get("IW"), v.get("W")) for k, v in found.items()}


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
    description: str = "",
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

    notes = []
    body = postprocess(source.read_text(), float_type, notes, header=header.name)
    source.write_text(
        banner(source.name, "CasADi-generated functions (post-processed, see docs/codegen.md)")
        + "".join(f"/* note: {n} */\n" for n in notes if n.startswith("float:"))
        + body
    )
    header.write_text(
        banner(header.name, "declarations of the CasADi-generated functions")
        + postprocess(header.read_text(), float_type)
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



# ----------------------------------------------------------------------------- wrapper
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


def _block(lines) -> str:
    """Lines as a template block (each ends with a newline; empty for no lines)."""
    return "".join(line + "\n" for line in lines)


def _fields(ports) -> str:
    return _block(f"  {p.c_decl()} /* {p.name}: {p.rows}x{p.cols} */" for p in ports)


def _wrapper(infos: dict, real: str, defines: dict, extra) -> tuple[str, str]:
    """The typed wrapper ``tscontrol_controller.h/.c`` (header text, source text)."""
    for k in defines:
        if not re.fullmatch(r"[A-Z][A-Z0-9_]*", k):
            raise InputError(f"codegen: define {k!r} is not an upper-case C identifier")
    def_block = _block(f"#define {k} {_c_value(v)}" for k, v in defines.items()) + ("\n" if defines else "")
    h_funcs, c_funcs, init, check = [], [], [], []
    for k, i in enumerate(infos.values(), start=1):
        n, w = i.name, i.wrapper
        up = w.upper()
        h_funcs.append(
            render("wrapper_function.h", SIGNATURE=i.signature(), UP=up, W=w, NAME=n, SZ_ARG=i.sz_arg,
                   SZ_RES=i.sz_res, SZ_IW=i.sz_iw, SZ_W=i.sz_w, IN_FIELDS=_fields(i.inputs),
                   OUT_FIELDS=_fields(i.outputs))
        )
        args = [f"  {w}_arg[{j}] = {'&' if p.nnz == 1 else ''}in->{p.field};" for j, p in enumerate(i.inputs)]
        args += [f"  {w}_res[{j}] = {'&' if p.nnz == 1 else ''}out->{p.field};" for j, p in enumerate(i.outputs)]
        # the pointer slots past the ports are CasADi's scratch (its code sets each one before
        # the call that reads it): cleared once in tsc_init, not in every call
        scratch = [f"  {w}_arg[{j}] = 0;" for j in range(len(i.inputs), i.sz_arg)]
        scratch += [f"  {w}_res[{j}] = 0;" for j in range(len(i.outputs), i.sz_res)]
        c_funcs.append(render("wrapper_function.c", SIGNATURE=i.signature(), UP=up, W=w, NAME=n, ARGS=_block(args)))
        init.append(render("wrapper_init.c", NAME=n, W=w) + (_block(scratch) + "\n" if scratch else ""))
        check.append(render("wrapper_check.c", NAME=n, UP=up, K=k))
    guard = WRAPPER_NAME.upper() + "_H"
    h = render(
        "wrapper.h", GUARD=guard, REAL=real, TSCONTROL_VERSION=__version__, CASADI_VERSION=ca.__version__,
        DEFINES=def_block, FUNCTIONS="".join(h_funcs), EXTRA=extra[0].rstrip() + "\n\n" if extra else "",
    )
    c = render(
        "wrapper.c", WRAPPER_NAME=WRAPPER_NAME, CASADI_NAME=CASADI_NAME, FUNCTIONS="".join(c_funcs),
        INIT="".join(init), CHECK="".join(check), EXTRA="\n" + extra[1].rstrip() + "\n" if extra else "",
    )
    return h, c


def _generic_main(infos: dict) -> str:
    """``main.c`` for any function set: every function once on zero inputs."""
    calls = []
    for i in infos.values():
        first = i.outputs[0]
        ref = f"out_{i.name}.{first.field}" + ("" if first.nnz == 1 else "[0]")
        calls.append(render("main_generic_call.c", W=i.wrapper, NAME=i.name, FIRST=first.name, REF=ref))
    return render("main_generic.c", WRAPPER_NAME=WRAPPER_NAME, CALLS="".join(calls))


def _makefile(real, phash, float_type, description) -> str:
    head = _banner(
        "Makefile", "build the generated controller", real, phash, {}, description, comment=("#", "#", "")
    )
    head = _block(line for line in head.splitlines() if "Functions:" not in line)
    words, lines = sorted(FORBIDDEN_SYMBOLS), [""]
    for w in words:  # the list as continued lines of at most about 80 characters
        if len(lines[-1]) + len(w) > 80:
            lines.append("")
        lines[-1] += (" " if lines[-1] else "") + w
    return render(
        "Makefile", BANNER=head, CFLAGS=" ".join(CFLAGS + (CFLAGS_FLOAT if float_type else ())),
        CASADI_NAME=CASADI_NAME, WRAPPER_NAME=WRAPPER_NAME, FORBIDDEN=" \\\n  ".join(lines),
    )
