"""The C post-processing of CasADi's output: text in, text out.

CasADi writes C that ``-std=c99 -O2 -Wall -Wextra -Werror -pedantic`` (and, for
``float``, ``-Wdouble-promotion -Wfloat-conversion``) rejects, with gcc or clang.
:func:`postprocess` fixes that without switching any warning off:

* :func:`include_own_header` and :func:`static_helpers`: every function has a prototype
  (clang ``-Wmissing-prototypes``, outside the strict flags);
* :func:`explicit_truth_values`: a real used as a truth value is compared with ``0.``
  (clang ``-Wfloat-conversion``: real to ``_Bool``);

* :func:`mark_unused_parameters`: parameters that a generated function does not use
  (``iw``, ``w``, ``mem``, ...) are marked ``(void)name;`` at the top of its body
  (``-Wunused-parameter``);
* :func:`inline_fmin_fmax`: CasADi's ``casadi_fmin``/``casadi_fmax`` helpers compare
  instead of calling ``fmin``/``fmax`` from libm (a call each on x86-64 and ARMv7; the
  controller step makes about 400 of them), with the same results as glibc's x86-64
  ``fmin``/``fmax`` (NaN operands ignored, the second operand on ties);
* :func:`direct_outputs`: an MX function whose last call computes its outputs has that call
  write them into the caller's arrays, instead of into its work vector followed by a
  ``casadi_copy`` of each (the controller step's 108 outputs: about 500 instructions per
  call on x86-64); the values are the same;
* :func:`scratch_null_outputs`: where such a last call writes the caller's arrays
  (``res1[k]=res[j];``), a null output pointer of the caller is replaced by the start of the
  work vector (``res1[k]=res[j] ? res[j] : w;``, a part of the work vector no input of that
  call lies in, and which the callee, an SX function, does not use), so that the callee need
  not test the pointer before each store (the controller step's memory and diagnostics: 98
  tests); a null output still receives nothing the caller sees;
* :func:`int_truth_values`: in the SX functions, every assignment gets its own variable and
  the results of comparisons and logic ops are ``int`` variables, not reals that are tested
  against ``0.`` again (about 100 Thumb-2 instructions of the controller step's LQR period);
  CasADi's ``if_else(c, x, y)`` pairs, ``(c?x:0)+(!c?y:0)``, become ``((c?x:y)+0.)``, and a
  symmetric box ``fmin(fmax(x, -c), c)`` becomes ``(fabs(x)<=c?x:(x>0.?c:-c))`` (the memory's
  and the measurements' boxes: about 240 Thumb-2 instructions of the LQR period) and a guarded
  divisor ``copysign(fmax(fabs(d), c), d)`` ``(fabs(d)>=c?d:copysign(c,d))`` (the PTC's: 50),
  and the saturation ``(|x|<=B?x:0)+(B<x?B:0)-(x<-B?B:0)`` one chain of tests (the LQR test's
  sanitised inputs: 55); the same values;
* :func:`int_free_switches`: the case index of an MX switch (``casadi.Function.conditional``)
  is a real; CasADi converts it with ``casadi_to_int``, a cast to the 64-bit ``casadi_int``,
  which 32-bit ARM makes a library call (``__aeabi_f2lz``, ``__aeabi_d2lz``); a two-case
  switch tests ``|index| >= 1`` instead (the same truth value for every index the cast
  defines) and a multi-case one casts to ``int`` (one instruction);
* :func:`nonnull_internal_pointers`: CasADi's functions test every input and output pointer
  for null (``arg[1]? arg[1][5] : 0``, ``if (res[0]!=0) res[0][3]=a;``), as its calling
  convention allows; a static function whose every call passes a work-vector pointer for an
  argument or result needs no test of it (the controller step's stages: about 60 tests and
  branches of the estimate stage alone);
* :func:`float_code` (``float_type=True``, CasADi option ``casadi_real: "float"``): every
  floating literal gets the suffix ``f`` and every ``<math.h>`` call its ``float`` variant
  (``sin`` -> ``sinf``, ``fmax`` -> ``fmaxf``, ...); CasADi itself writes double literals
  and double functions, which ``-Wfloat-conversion`` rejects.

Comments and string literals are left untouched.
"""

from __future__ import annotations

import math
import re

from tscontrol.errors import TscontrolError

#: ``<math.h>`` functions and their ``float`` variants (C99 7.12).
MATH_FUNCTIONS = (
    "acos asin atan atan2 cos sin tan acosh asinh atanh cosh sinh tanh exp exp2 expm1 "
    "frexp ldexp log log10 log1p log2 logb modf scalbn cbrt fabs hypot pow sqrt erf erfc "
    "lgamma tgamma ceil floor nearbyint rint round trunc fmod remainder copysign nextafter "
    "fdim fmax fmin fma"
).split()


_TOKEN = re.compile(
    r"(?P<comment>/\*.*?\*/|//[^\n]*)"
    r"|(?P<string>\"(?:\\.|[^\"\\\n])*\"|'(?:\\.|[^'\\\n])*')"
    r"|(?P<number>(?<![\w.])(?:\d+\.\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)[fFlL]?(?![\w.]))"
    r"|(?P<ident>[A-Za-z_]\w*)",
    re.S,
)


FLT_MIN = 1.1754943508222875e-38  # smallest normal float
FLT_MAX = 3.4028234663852886e38


def float_code(text: str, notes: list | None = None) -> str:
    """Suffix floating literals with ``f`` and call the float variants of ``<math.h>``.

    A nonzero literal below ``FLT_MIN`` in magnitude (a guard such as ``1e-300``, which
    would round to 0 in float and change what the guard does) becomes ``FLT_MIN``; one
    above ``FLT_MAX`` becomes ``FLT_MAX``.  Each such change is appended to ``notes``.
    """
    math = set(MATH_FUNCTIONS)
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


_DECLARATIONS = re.compile(
    r"(?:\n[ \t]*(?:const[ \t]+)?(?:casadi_real|casadi_int|int|double|float)\b"
    r"(?:[ \t,*]*\w+(?:=\w+\+\d+)?)*[ \t]*;[ \t]*(?=\n))+"
)


def mark_unused_parameters(text: str) -> str:
    """Insert ``(void)p;`` for every parameter a function definition never uses.

    The marks go after the declarations that open the body (without initialiser, or
    initialised with an offset pointer such as ``*w0=w+73``, as CasADi's MX code declares its
    work pointers), so the body still declares before it states.
    """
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
            # after the leading declarations: C89-style code (clang -Wdeclaration-after-statement)
            decls = _DECLARATIONS.match(text, open_brace + 1)
            at = decls.end() if decls else open_brace + 1
            edits.append((at, "\n" + "".join(f"  (void){n};\n" for n in unused)))
    for at, ins in reversed(edits):
        # keep a one-line body such as "{ }" readable: the insertion starts on a new line
        text = text[:at] + ins.rstrip("\n") + ("\n" if text[at] != "\n" else "") + text[at:]
    return text


# CasADi's SX code uses a real as a truth value in four shapes (if_else_zero, not, and, or);
# the operands are its work variables a0, a01, a001, ...
_REAL_TRUTH = re.compile(
    r"\((?P<c>a\d+)\?"
    r"|\(!(?P<n>a\d+)\)"
    r"|\((?P<l>a\d+)(?P<op>&&|\|\|)(?P<r>a\d+)\)"
)


def explicit_truth_values(text: str) -> str:
    """Write CasADi's real-valued truth tests as comparisons with ``0.``.

    ``(a?b:0)``, ``(!a)``, ``(a&&b)`` and ``(a||b)`` on ``casadi_real`` work variables
    convert a real to ``_Bool``, which clang's ``-Wfloat-conversion`` rejects (gcc's does
    not).  They become ``(a!=0.?b:0)``, ``(a==0.)``, ``(a!=0.&&b!=0.)`` and
    ``(a!=0.||b!=0.)``: the same value for every real, NaN included (NaN is true, as
    ``NaN!=0.``), and a comparison with a literal, which ``-Wfloat-equal`` accepts.
    Comments and string literals are left untouched.
    """

    def sub(m):
        if m.group("c"):
            return f"({m.group('c')}!=0.?"
        if m.group("n"):
            return f"({m.group('n')}==0.)"
        return f"({m.group('l')}!=0.{m.group('op')}{m.group('r')}!=0.)"

    return _outside_comments(text, lambda code: _REAL_TRUTH.sub(sub, code))


_HELPER_DEF = re.compile(r"^(?:casadi_real|casadi_int|void) (casadi_\w+)\(", re.M)


def static_helpers(text: str) -> str:
    """Make CasADi's inline helpers (``casadi_real casadi_fmin(...) {``, ``void casadi_copy(...) {``) ``static``.

    They are internal to the file (prefixed by a macro), and external linkage without a
    prototype is what clang's ``-Wmissing-prototypes`` reports.  A helper that nothing else
    references stays as it is (``static`` would make it ``-Wunused-function``).
    """

    def sub(m):
        uses = len(re.findall(rf"\b{re.escape(m.group(1))}\b", text))
        return "static " + m.group(0) if uses > 1 else m.group(0)

    return _HELPER_DEF.sub(sub, text)


def include_own_header(text: str, header: str) -> str:
    """Include ``header`` after ``#include <math.h>``: the exported functions then have
    prototypes (clang ``-Wmissing-prototypes``), and the compiler checks them against it."""
    anchor = "#include <math.h>\n"
    if anchor not in text:
        raise TscontrolError("codegen: no '#include <math.h>' in CasADi output")
    return text.replace(anchor, anchor + f'#include "{header}"\n', 1)


def _outside_comments(text: str, fn) -> str:
    """``fn`` applied to the code between comments and string literals."""
    out, pos = [], 0
    for m in re.finditer(r"/\*.*?\*/|//[^\n]*|\"(?:\\.|[^\"\\\n])*\"|'(?:\\.|[^'\\\n])*'", text, re.S):
        out += [fn(text[pos : m.start()]), m.group(0)]
        pos = m.end()
    out.append(fn(text[pos:]))
    return "".join(out)


_FMINMAX = re.compile(
    r"(static casadi_real casadi_(?P<op>fmin|fmax)\(casadi_real x, casadi_real y\) \{\n)(?P<body>.*?)(\n\}\n)", re.S)


def inline_fmin_fmax(text: str) -> str:
    """Replace the bodies of CasADi's ``casadi_fmin``/``casadi_fmax`` helpers by comparisons.

    ``fmin(x, y)`` is ``x`` if ``x < y`` or ``y`` is NaN, else ``y`` (``fmax`` with ``>``):
    a NaN operand is ignored, as C99 F.9.9.2-3 require, and on ties (``+0``, ``-0``) the
    second operand is returned, as glibc's x86-64 ``fmin``/``fmax`` (``minsd``/``maxsd``)
    and hence CasADi's virtual machine do.  Raises if CasADi's helpers are not found
    although the text calls them.
    """
    found = []

    def sub(m):
        found.append(m.group("op"))
        cmp = "<" if m.group("op") == "fmin" else ">"
        return m.group(1) + f"  return (x {cmp} y || isnan(y)) ? x : y;" + m.group(4)

    text = _FMINMAX.sub(sub, text)
    for op in ("fmin", "fmax"):
        if op not in found and re.search(rf"\bcasadi_{op}\(", text):
            raise TscontrolError(f"codegen: CasADi's casadi_{op} helper has an unexpected form")
    return text


_LAST_CALL = re.compile(
    r"(?P<set>(?:  res1\[\d+\]=w\d+;\n)+)"
    r"(?P<call>  if \(casadi_f\d+\(arg1, res1, iw, w, 0\)\) return 1;\n)"
    r"(?P<copies>(?:  casadi_copy\(w\d+, \d+, res\[\d+\]\);\n)+)"
    r"(?P<end>  return 0;\n\})"
)


def direct_outputs(text: str) -> str:
    """Let the last call of an MX function write the function's outputs in place.

    CasADi's MX code evaluates its last call into work vectors and then copies each of them
    into the caller's output (``res1[k]=w16; casadi_fN(arg1, res1, ...); casadi_copy(w16, 71,
    res[1]);``).  Where such a copy is the only use of the work vector after the call, the call
    gets the caller's array instead (``res1[k]=res[1];``) and the copy goes; a work pointer no
    longer used loses its declaration.  The callee writes the same values, and skips an output
    whose pointer is null as ``casadi_copy`` did.  The caller's output arrays must then not
    alias its inputs (the callee may write an output before it has read every input), which
    CasADi's calling convention does not promise anyway.
    """

    def body_edit(m):
        sets = re.findall(r"res1\[(\d+)\]=(w\d+);", m.group("set"))
        copies = re.findall(r"casadi_copy\((w\d+), (\d+), res\[(\d+)\]\);", m.group("copies"))
        src = [w for _, w in sets]
        target = {}
        keep = []
        copied = [w for w, _, _ in copies]
        for w, n, j in copies:
            if src.count(w) == 1 and copied.count(w) == 1:
                target[w] = j
            else:
                keep.append(f"  casadi_copy({w}, {n}, res[{j}]);\n")
        new_set = "".join(f"  res1[{k}]=" + (f"res[{target[w]}]" if w in target else w) + ";\n" for k, w in sets)
        return new_set + m.group("call") + "".join(keep) + m.group("end"), list(target)

    def edit(body):
        m = _LAST_CALL.search(body)
        if m is None or m.end() != len(body):
            return None
        new_tail, moved = body_edit(m)
        body = body[: m.start()] + new_tail
        for w in moved:  # the work pointer's declaration goes if nothing uses it any more
            if len(re.findall(rf"\b{w}\b", body)) == 1:
                body = re.sub(rf"(?:, \*{w}=w\+\d+(?=[,;]))|(?:\*{w}=w\+\d+, )", "", body, count=1)
            if re.search(rf"\b{w}\b", body) and not re.search(rf"\b{w}\b(?!=w\+)", body):
                raise TscontrolError(f"codegen: could not drop the declaration of {w}")
        return body

    return _edit_function_bodies(text, edit)


def _edit_function_bodies(text: str, edit) -> str:
    """``text`` with the body ``{...}`` of every function definition replaced by ``edit(body)``
    where that is not ``None``."""
    out, pos = [], 0
    for f in _FUNC_DEF.finditer(text):
        open_brace = f.end() - 1
        close = _matching_brace(text, open_brace)
        body = edit(text[open_brace : close + 1])
        if body is None:
            continue
        out += [text[pos:open_brace], body]
        pos = close + 1
    out.append(text[pos:])
    return "".join(out)


_DECL_OFFSET = re.compile(r"\*w\d+=w\+(\d+)\b")


def scratch_null_outputs(text: str) -> str:
    """Give the last call of an MX function a work-vector scratch for a null output of its caller.

    After :func:`direct_outputs` the last call of an MX function may write straight into the
    caller's arrays (``res1[1]=res[1];``), which CasADi's convention allows to be null; the
    callee then tests the pointer before every store.  Where the callee uses no work vector (an
    SX function: ``w`` appears only in its parameter list) and every work pointer of the caller
    starts at ``w+n`` or later, with ``n`` at least the size of each such output, ``res1[k]=res[j]
    ? res[j] : w;`` points a null output at ``w[0 .. n)``: no input of the call lies there (the
    inputs are the work pointers, the caller's scalars and its own inputs), the callee only
    writes its outputs (never reads them), and the values written to a real output are the same.
    :func:`nonnull_internal_pointers` then drops the callee's tests.
    """
    sigs = {m.group(5): m for m in _SIGNATURE.finditer(text)}
    sizes = {}  # C name -> sizes of its outputs
    for name, m in sigs.items():
        sizes[name] = [int(x.group(1)) if x else 1 for x in
                       (re.search(r"\[(\d+)\]", o) for o in m.group(3).split(","))] if m.group(3).strip() else []

    def callee_uses_w(name):
        m = sigs[name]
        b0 = text.index("{", m.end())
        body = text[b0 + 1:_matching_brace(text, b0)]
        return re.search(r"\bw\b", body.replace("(void)w;", "")) is not None

    def edit(body):
        m = _LAST_CALL_DIRECT.search(body)
        if m is None or m.end() != len(body) or m.group("callee") not in sigs or callee_uses_w(m.group("callee")):
            return None
        offs = [int(o) for o in _DECL_OFFSET.findall(body)]
        outs = sizes[m.group("callee")]
        n = min(offs) if offs else 0
        sets = re.findall(r"res1\[(\d+)\]=res\[(\d+)\];", m.group("set"))
        if not sets or not offs or any(int(k) >= len(outs) or outs[int(k)] > n for k, _ in sets):
            return None
        new_set = re.sub(r"res1\[(\d+)\]=res\[(\d+)\];", r"res1[\1]=res[\2] ? res[\2] : w;", m.group("set"))
        return body[: m.start("set")] + new_set + body[m.end("set"):]

    return _edit_function_bodies(text, edit)


_LAST_CALL_DIRECT = re.compile(
    r"(?P<set>(?:  res1\[\d+\]=(?:w\d+|res\[\d+\]);\n)+)"
    r"  if \((?P<callee>casadi_f\d+)\(arg1, res1, iw, w, 0\)\) return 1;\n"
    r"  return 0;\n\}"
)


_IF_INDEX = "  if (arg[0] ? casadi_to_int(*arg[0]) : 0) {\n"
_SWITCH_INDEX = "  switch (arg[0] ? casadi_to_int(*arg[0]) : 0) {\n"


def int_free_switches(text: str) -> str:
    """The case index of CasADi's MX switches without the cast to the 64-bit ``casadi_int``.

    A two-case switch, ``if (arg[0] ? casadi_to_int(*arg[0]) : 0)``, becomes ``if (arg[0] ?
    (*arg[0] >= 1. || *arg[0] <= -1.) : 0)``: the cast is nonzero exactly when the index is
    at least 1 in magnitude (for every index the cast defines, |index| < 2^63).  A switch
    with more cases casts to ``int`` instead (``switch (arg[0] ? (int) *arg[0] : 0)``): the
    same case for every index of ``int``'s range (the controller's cases are 0, 1, 2).
    """
    text = text.replace(_IF_INDEX, "  if (arg[0] ? (*arg[0] >= 1. || *arg[0] <= -1.) : 0) {\n")
    return text.replace(_SWITCH_INDEX, "  switch (arg[0] ? (int) *arg[0] : 0) {\n")


_SX_DECL = re.compile(r"^  casadi_real (a\d+(?:, a\d+)*);$")
_SX_ASSIGN = re.compile(r"^  (a\d+)=(.*);$")
_WORK_VAR = re.compile(r"\ba\d+\b")
_CMP = re.compile(r"^\((a\d+)(<|<=|==|!=)(a\d+)\)$")
_LOGIC = re.compile(r"^\((a\d+)(&&|\|\|)(a\d+)\)$")
_NEG = re.compile(r"^\(!(a\d+)\)$")
_SELECT = re.compile(r"^\((a\d+)\?(a\d+):0\)$")


def int_truth_values(text: str) -> str:
    """Truth values of CasADi's SX code as ``int`` variables instead of reals.

    CasADi keeps every intermediate in a real work variable, truth values too: ``a3=(a1<a2);``
    stores ``1.`` or ``0.`` and ``a5=(a3?a4:0);`` tests it against zero again (on ARMv7 VFP a
    compare, a flag transfer and two conditional moves to make the real, then another compare
    and transfer to test it).  In a straight-line SX body (assignments to ``aN``, output
    stores, ``return``), every assignment gets a variable of its own (static single
    assignment: ``a3`` assigned twice becomes two variables), and the results of comparisons,
    ``!``, ``&&`` and ``||`` become ``int`` variables ``bN`` (the C value of the test, 0 or
    1).  Where such a value is tested it is used as it is; where it enters arithmetic, a
    store or a call it converts to exactly ``0.`` or ``1.``, the value the real held.  A real
    tested as a truth value is compared with ``0.`` (as :func:`explicit_truth_values` writes
    it; ``NaN`` is true in both); an ``int`` read as a value is converted explicitly,
    ``(casadi_real)bN`` (two of them would otherwise be added or multiplied as integers).
    CasADi's ``if_else`` pairs then become one selection (:func:`_fused_selections`) and the
    symmetric boxes one test of the absolute value (:func:`_boxes`).  The same
    values, signed zeros included (a NaN stays a NaN; gcc keeps no NaN's sign either way).
    Bodies of any other shape are left as they are.
    """
    out, pos = [], 0
    for f in _FUNC_DEF.finditer(text):
        open_brace = f.end() - 1
        close = _matching_brace(text, open_brace)
        new = _int_truth_body(text[open_brace + 1 : close])
        if new is not None:
            out += [text[pos : open_brace + 1], new]
            pos = close
    out.append(text[pos:])
    return "".join(out)


def _int_truth_body(body: str):
    lines = body.split("\n")
    decl = [i for i, ln in enumerate(lines) if _SX_DECL.match(ln)]
    if not decl:
        return None
    for i, ln in enumerate(lines):
        st = ln.strip()
        if i in decl or not st or st.startswith("(void)") or st == "return 0;" or _SX_ASSIGN.match(ln):
            continue
        if re.fullmatch(r"(?:if \(res\[\d+\]!=0\) )?res\[\d+\]\[\d+\]=a\d+;", st):
            continue
        return None  # not a straight-line SX body
    cur = {}  # CasADi's variable -> (new name, is int)
    reals, ints = [], []

    def ref(v):
        if v not in cur:
            raise TscontrolError(f"codegen: {v} read before it is assigned")
        return cur[v]

    def truth(v):  # v in a truth context
        name, is_int = ref(v)
        return name if is_int else f"{name}!=0."

    def value(v):  # v where a value is read: an int converted (C would add two ints as ints)
        name, is_int = ref(v)
        return f"(casadi_real){name}" if is_int else name

    new_lines = []
    for i, ln in enumerate(lines):
        if i in decl:
            continue
        m = _SX_ASSIGN.match(ln)
        if not m:
            new_lines.append(_WORK_VAR.sub(lambda x: value(x.group(0)), ln) if "=a" in ln else ln)
            continue
        target, rhs = m.group(1), m.group(2)
        is_int = True
        if mm := _CMP.match(rhs):
            expr = f"({value(mm.group(1))}{mm.group(2)}{value(mm.group(3))})"
        elif mm := _LOGIC.match(rhs):
            expr = f"({truth(mm.group(1))}{mm.group(2)}{truth(mm.group(3))})"
        elif mm := _NEG.match(rhs):
            name, was_int = ref(mm.group(1))
            expr = f"(!{name})" if was_int else f"({name}==0.)"
        elif mm := _SELECT.match(rhs):
            expr, is_int = f"({truth(mm.group(1))}?{value(mm.group(2))}:0)", False
        else:
            expr, is_int = _WORK_VAR.sub(lambda x: value(x.group(0)), rhs), False
        names = ints if is_int else reals
        name = f"{'b' if is_int else 'a'}{len(names)}"
        names.append(name)
        cur[target] = (name, is_int)
        new_lines.append(f"  {name}={expr};")
    new_lines = _boxes(_fused_selections(new_lines))
    assigned = {m.group(1) for m in map(re.compile(r"^  ([ab]\d+)=").match, new_lines) if m}
    head = []
    for kind, names in (("casadi_real", reals), ("int", ints)):
        names = [n for n in names if n in assigned]
        for k in range(0, len(names), 12):
            head.append(f"  {kind} {', '.join(names[k:k + 12])};")
    at = decl[0]
    return "\n".join(new_lines[:at] + head + new_lines[at:])


_SSA_DEF = re.compile(r"^  ([ab]\d+)=(.*);$")
_SSA_NAME = re.compile(r"\b[ab]\d+\b")
_NUMBER = re.compile(r"-?(?:\d+\.\d*(?:e[+-]?\d+)?|\.\d+(?:e[+-]?\d+)?|\d+e[+-]?\d+)")


def _ssa_index(lines):
    """``(defs, uses, consts)`` of a single-assignment body: ``name -> (line index, right-hand
    side)``, how often each name is read, and the names defined as a number literal."""
    defs, uses, consts = {}, {}, {}
    for i, ln in enumerate(lines):
        m = _SSA_DEF.match(ln)
        rhs = m.group(2) if m else ln
        for v in _SSA_NAME.findall(rhs):
            uses[v] = uses.get(v, 0) + 1
        if m:
            defs[m.group(1)] = (i, rhs)
            if _NUMBER.fullmatch(rhs):
                consts[m.group(1)] = float(rhs)
    return defs, uses, consts

def _fused_selections(lines):
    """``if_else`` pairs of :func:`int_truth_values`'s single-assignment body as one selection.

    ``p=(c?x:0); n=(!c); q=(n?y:0); r=(p+q);`` (CasADi's ``if_else(c, x, y)``) becomes
    ``r=((c?x:y)+0.);`` where ``p`` and ``q`` are read only by the sum (``n`` goes too if nothing
    else reads it): the sum added ``+0`` to the selected operand, as ``+0.`` does (``-0`` gives
    ``+0``, NaN stays NaN); the other operand is not read in either form."""
    defs, uses, _ = _ssa_index(lines)
    drop, edit = set(), {}
    for r, (i, rhs) in defs.items():
        m = re.fullmatch(r"\((a\d+)\+(a\d+)\)", rhs)
        if not m:
            continue
        for p, q in ((m.group(1), m.group(2)), (m.group(2), m.group(1))):
            if p not in defs or q not in defs or uses.get(p) != 1 or uses.get(q) != 1 or {p, q} & drop:
                continue
            sp = re.fullmatch(r"\((b\d+|a\d+!=0\.)\?(a\d+):0\)", defs[p][1])
            sq = re.fullmatch(r"\((b\d+)\?(a\d+):0\)", defs[q][1])
            if not (sp and sq) or sq.group(1) not in defs:
                continue
            c, n = sp.group(1), sq.group(1)
            neg = defs[n][1]
            if neg != (f"(!{c})" if c.startswith("b") else f"({c[:-4]}==0.)"):
                continue
            edit[i] = f"  {r}=(({c}?{sp.group(2)}:{sq.group(2)})+0.);"
            drop |= {defs[p][0], defs[q][0]}
            uses[n] -= 1
            break
    for n, (i, rhs) in defs.items():  # negations no longer read
        if n.startswith("b") and uses.get(n, 0) == 0 and re.fullmatch(r"\(!b\d+\)|\(a\d+==0\.\)", rhs):
            drop.add(i)
    return [edit.get(i, ln) for i, ln in enumerate(lines) if i not in drop]


def _boxes(lines):
    """A symmetric box ``casadi_fmin(casadi_fmax(x, -c), c)`` (``c > 0`` a literal) as
    ``(fabs(x)<=c?x:(x>0.?c:-c))`` in :func:`int_truth_values`'s single-assignment body, where
    the inner ``fmax`` is read only by the ``fmin``: one compare of ``|x|`` on the way of a value
    inside the box instead of two compares and two selections.  The same value for every ``x``:
    inside the box, its ends and ``-0`` included, ``x`` (``fmax(-0, -c)`` is ``-0``, and a tie
    returns the end, the same number); above it ``c``; below it and NaN ``-c`` (``fmax(NaN, -c)``
    is ``-c``).  (An asymmetric box as ``x>lo&&x<hi`` made no difference on Thumb-2.)  Likewise a
    guarded divisor ``copysign(fmax(fabs(d), c), d)`` becomes ``(fabs(d)>=c?d:copysign(c,d))``:
    ``d`` where ``|d| >= c`` (``fmax`` gives ``|d|``, or ``c = |d|`` on a tie, and ``copysign``
    restores ``d``), else ``copysign(c, d)``, a NaN ``d`` included (``fmax(NaN, c)`` is ``c``).
    And the saturation ``(|x|<=B?x:0) + (B<x?B:0) - (x<-B?B:0)`` (NaN to 0; the SQTOC's
    ``_sanitise``) becomes ``(fabs(x)<=B?x+0.:(B<x?B:(x<-B?-B:0.)))``: inside ``x+0`` (as the
    sums added ``+0``), above ``B``, below ``-B``, NaN ``+0``, as before."""
    defs, uses, consts = _ssa_index(lines)
    drop, edit = set(), {}

    def once(name, pattern):
        """The match of ``pattern`` on the definition of ``name``, where it is defined and read once."""
        return re.fullmatch(pattern, defs[name][1]) if name in defs and uses.get(name) == 1 else None

    fmax, sel, lt = r"casadi_fmax\((a\d+),(a\d+)\)", r"\((b\d+)\?(a\d+):0\)", r"\((a\d+)<(a\d+)\)"
    for z, (i, rhs) in defs.items():
        m = re.fullmatch(r"casadi_fmin\((a\d+),(a\d+)\)", rhs)
        mi = m and once(m.group(1), fmax)
        if not mi:
            continue
        (y, hi), (x, lo) = m.groups(), mi.groups()
        c = consts.get(hi)
        if c is None or not 0.0 < c < math.inf or consts.get(lo) != -c:
            continue
        edit[i] = f"  {z}=(fabs({x})<={hi}?{x}:({x}>0.?{hi}:{lo}));"
        drop.add(defs[y][0])
    # a saturation that maps NaN to 0, (|x|<=B?x:0) + (B<x?B:0) - (x<-B?B:0): one chain of tests
    # w = t - v, t = q + s, v = (u ? B : 0), q = (p ? x : 0), s = (r ? B : 0), p = |x| <= B,
    # r = B < x, u = x < -B; each of them read only there
    for w_, (i, rhs) in defs.items():
        m = None if i in edit else re.fullmatch(r"\((a\d+)-(a\d+)\)", rhs)
        mt, mv = (once(m.group(1), r"\((a\d+)\+(a\d+)\)"), once(m.group(2), sel)) if m else (None, None)
        mq, ms = (once(mt.group(1), sel), once(mt.group(2), sel)) if mt and mv else (None, None)
        if not (mq and ms):
            continue
        (p_, x), (r_, bs), (u, bv) = mq.groups(), ms.groups(), mv.groups()
        mp, mr, mu = once(p_, r"\((a\d+)<=(a\d+)\)"), once(r_, lt), once(u, lt)
        if not (mp and mr and mu) or defs.get(mp.group(1), (0, ""))[1] != f"casadi_fabs({x})":
            continue
        big = consts.get(mp.group(2))
        if (big is None or not 0.0 < big < math.inf or mr.groups() != (mp.group(2), x) or bs != mp.group(2)
                or bv != mp.group(2) or mu.group(1) != x or consts.get(mu.group(2)) != -big):
            continue
        b_, nb = mp.group(2), mu.group(2)
        edit[i] = f"  {w_}=(fabs({x})<={b_}?{x}+0.:({b_}<{x}?{b_}:({x}<{nb}?{nb}:0.)));"
        drop |= {defs[n][0] for n in (*m.groups(), *mt.groups(), u, p_, r_)}
        if uses.get(mp.group(1)) == 1:
            drop.add(defs[mp.group(1)][0])
    # the guarded divisors
    for z, (i, rhs) in defs.items():
        m = None if i in edit else re.fullmatch(r"copysign\((a\d+),(a\d+)\)", rhs)
        mg = m and once(m.group(1), fmax)
        if not mg:
            continue
        (g, d), (a, c) = m.groups(), mg.groups()
        if defs.get(a, (0, ""))[1] != f"casadi_fabs({d})" or not 0.0 < consts.get(c, -1.0) < math.inf:
            continue
        edit[i] = f"  {z}=(fabs({d})>={c}?{d}:copysign({c},{d}));"
        drop.add(defs[g][0])
        if uses.get(a) == 1:
            drop.add(defs[a][0])
    return [edit.get(i, ln) for i, ln in enumerate(lines) if i not in drop]


_SIGNATURE = re.compile(r"/\* (\w+):\((.*?)\)->\((.*?)\) \*/\n(static int|CASADI_SYMBOL_EXPORT int) (casadi_f\d+)\(")
_CALL = re.compile(r"\b(casadi_f\d+)\(([^(),]+), ([^(),]+), iw, w, (?:0|mem)\)")
_PTR_SET = re.compile(r"\b(arg1|res1)\[(\d+)\]=([^;]+);")


def _ports(spec: str) -> int:
    return 0 if not spec.strip() else len(spec.split(","))


def nonnull_internal_pointers(text: str) -> str:
    """Drop the null tests of the pointers that every call of a static CasADi function passes
    non-null.

    An MX function calls its parts as ``arg1[k]=w12; res1[k]=(&w09); casadi_fN(arg1, res1, iw,
    w, 0)`` (pointers into its work vector, never null; an input it was given may be null and is
    passed on as ``wr05 = arg[5] ? arg[5] : casadi_zeros``), and a switch passes its own pointers
    on (``casadi_fN(arg+1, res, ...)``).  Where every call of ``casadi_fN`` gives argument
    ``k`` (result ``k``) such a pointer, ``arg[k]? arg[k][j] : 0`` becomes ``arg[k][j]`` and ``if
    (res[k]!=0) res[k][j]=`` becomes ``res[k][j]=`` in its body: the same values, fewer tests.
    An exported function's own pointers, an output handed to a part (``res1[k]=res[2]``) and a
    pointer set to 0 stay tested.
    """
    funcs = {}  # C name -> (n_in, n_out, exported, body start, body end)
    for m in _SIGNATURE.finditer(text):
        open_brace = text.index("{", m.end())
        funcs[m.group(5)] = (_ports(m.group(2)), _ports(m.group(3)), m.group(4) != "static int", open_brace,
                             _matching_brace(text, open_brace))
    if not funcs:
        return text

    def safe_value(body, v):
        v = v.strip()
        if re.fullmatch(r"\(&w\d+\)", v):
            return True
        if re.fullmatch(r"w\d+", v):
            return re.search(rf"\*{v}=w\+\d+\b", body) is not None
        if re.fullmatch(r"wr\d+", v):
            return re.search(rf"\b{v} = arg\[\d+\] \? arg\[\d+\] : casadi_zeros;", body) is not None
        if re.fullmatch(r"res\[(\d+)\] \? res\[\1\] : w", v):  # scratch_null_outputs
            return True
        return False

    # per call: which argument / result positions are non-null, in terms of the caller's own
    # (a pass-through "arg+1, res" call depends on what the caller itself is given)
    calls = {f: [] for f in funcs}
    for caller, (_, _, _, b0, b1) in funcs.items():
        body = text[b0:b1]
        for m in _CALL.finditer(body):
            callee, a, r = m.group(1), m.group(2).strip(), m.group(3).strip()
            if callee not in funcs:
                continue
            n_in, n_out = funcs[callee][:2]
            if a == "arg1" and r == "res1":
                last = {}
                for pm in _PTR_SET.finditer(body, 0, m.start()):
                    last[(pm.group(1), int(pm.group(2)))] = pm.group(3)
                args = [("const", safe_value(body, last.get(("arg1", k), "0"))) for k in range(n_in)]
                ress = [("const", safe_value(body, last.get(("res1", k), "0"))) for k in range(n_out)]
            elif a.startswith("arg+") and r == "res":
                off = int(a[4:])
                args = [("arg", caller, k + off) for k in range(n_in)]
                ress = [("res", caller, k) for k in range(n_out)]
            else:
                args = [("const", False)] * n_in
                ress = [("const", False)] * n_out
            calls[callee].append((args, ress))

    known = {}

    def nonnull(kind, f, k, depth=0):
        key = (kind, f, k)
        if key in known:
            return known[key]
        if funcs[f][2] or not calls[f] or depth > 20:  # exported, never called, or too deep
            return False
        ok = True
        for args, ress in calls[f]:
            src = (args if kind == "arg" else ress)[k]
            ok = ok and (src[1] if src[0] == "const" else nonnull(src[0], src[1], src[2], depth + 1))
        known[key] = ok
        return ok

    edits = []
    for f, (n_in, n_out, exported, b0, b1) in funcs.items():
        if exported:
            continue
        body = text[b0:b1]
        new = body
        for k in range(n_in):
            if nonnull("arg", f, k):
                new = re.sub(rf"\barg\[{k}\]\? arg\[{k}\]\[(\d+)\] : 0", rf"arg[{k}][\1]", new)
        for k in range(n_out):
            if nonnull("res", f, k):
                new = re.sub(rf"if \(res\[{k}\]!=0\) res\[{k}\]\[", f"res[{k}][", new)
        if new != body:
            edits.append((b0, b1, new))
    for b0, b1, new in reversed(edits):
        text = text[:b0] + new + text[b1:]
    return text


def postprocess(text: str, float_type: bool, notes: list | None = None, header: str | None = None) -> str:
    """CasADi's C ``text`` as the strict flags accept it, with gcc and clang (see the module
    docstring).

    ``header``: for a source file, the name of its CasADi header, included by
    :func:`include_own_header`.  Changes of constants that do not fit the ``float`` range
    are appended to ``notes``.
    """
    if header is not None:
        text = include_own_header(text, header)
        text = direct_outputs(text)  # before static_helpers: a helper it leaves unused stays non-static
        text = scratch_null_outputs(text)
        text = static_helpers(text)
        text = inline_fmin_fmax(text)
        text = int_free_switches(text)
        text = nonnull_internal_pointers(text)
        text = int_truth_values(text)
    text = explicit_truth_values(text)
    text = mark_unused_parameters(text)
    if float_type:
        text = float_code(text, notes)
    return text
