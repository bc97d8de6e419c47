"""The C post-processing of CasADi's output: text in, text out.

CasADi writes C that ``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic`` (and, for
``float``, ``-Wdouble-promotion -Wfloat-conversion``) rejects.  :func:`postprocess` fixes
that without switching any warning off:

* :func:`mark_unused_parameters`: parameters that a generated function does not use
  (``iw``, ``w``, ``mem``, ...) are marked ``(void)name;`` at the top of its body
  (``-Wunused-parameter``);
* :func:`float_code` (``float_type=True``, CasADi option ``casadi_real: "float"``): every
  floating literal gets the suffix ``f`` and every ``<math.h>`` call its ``float`` variant
  (``sin`` -> ``sinf``, ``fmax`` -> ``fmaxf``, ...); CasADi itself writes double literals
  and double functions, which ``-Wfloat-conversion`` rejects.

Comments and string literals are left untouched.
"""

from __future__ import annotations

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


def mark_unused_parameters(text: str) -> str:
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


def postprocess(text: str, float_type: bool, notes: list | None = None) -> str:
    """CasADi's C ``text`` as the strict flags accept it (see the module docstring).

    Changes of constants that do not fit the ``float`` range are appended to ``notes``.
    """
    text = mark_unused_parameters(text)
    if float_type:
        text = float_code(text, notes)
    return text
